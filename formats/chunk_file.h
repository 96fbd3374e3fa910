// The crash-safe framing shared by a take's binary files (centroids.bin version 2,
// raw.bin): a 16-byte file header, then checksummed chunks.
//
//   file header: magic (8 bytes), u32 version, u32 camera_count
//   chunk, repeated:
//     u32 magic "CHNK" (file order), u32 chunk index (0, 1, ...), u32 payload bytes,
//     u32 record count, u32 CRC-32 of the payload, u32 CRC-32 of the 20 header bytes
//     before it; then the payload.
// Little-endian throughout. A chunk reaches the OS in one write(2): a kill -9 leaves
// every chunk before the one being written intact, and at most that one cut short,
// which the reader reports as a truncated tail. The header's own CRC lets a reader
// trust the payload length before reading it, and lets it find the next chunk after a
// damaged one (scan for "CHNK" whose header CRC checks).
//
// CRC-32 is the IEEE 802.3 / zlib one (reflected polynomial 0xEDB88320, initial value
// and final xor 0xFFFFFFFF); crc32("123456789") = 0xCBF43926.
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>
#include <stdexcept>
#include <string>
#include <vector>

namespace mocap::formats {

// Every error reading or writing a take's files.
class TakeError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// zlib's crc32(crc, data, n): crc32(crc32(0, a), b) is the CRC of a followed by b.
std::uint32_t crc32(const void* data, std::size_t bytes, std::uint32_t crc = 0);

inline constexpr std::size_t kChunkFileHeaderBytes = 16;
inline constexpr std::size_t kChunkHeaderBytes = 24;
inline constexpr std::uint32_t kChunkMagic = 0x4B4E4843;  // "CHNK" in file order

// Little-endian encoding, byte by byte, whatever the host's byte order.
template <typename U>
void putLE(char* out, U value) {
  for (std::size_t i = 0; i < sizeof(U); ++i) out[i] = static_cast<char>((value >> (8 * i)) & 0xFF);
}
template <typename U>
U getLE(const char* in) {
  U value = 0;
  for (std::size_t i = 0; i < sizeof(U); ++i)
    value = static_cast<U>(value | (static_cast<U>(static_cast<unsigned char>(in[i])) << (8 * i)));
  return value;
}

// One thing wrong in a take file that the reader stepped over.
struct TakeDamage {
  std::uint32_t chunk_index = 0;    // the chunk expected at that place
  std::uint64_t byte_offset = 0;    // where the damage starts in the file
  std::string what;                 // the field and what was wrong with it
  std::uint64_t bytes_skipped = 0;  // bytes not read because of it
};
// "chunk 17 at byte 81234: <what> (5144 bytes skipped)"
std::string toString(const TakeDamage& damage);

// How a take's chunked files are read.
struct ReadOptions {
  // Skip and report damaged chunks instead of throwing (see ChunkFileReader).
  bool tolerate_damage = false;
};

// Appends chunks to a file it creates. One thread at a time. The payload buffer is
// allocated once (reserve) and reused; it grows only for a chunk larger than any
// before it.
class ChunkFileWriter {
 public:
  // Creates `path` (O_EXCL: an existing file is refused with TakeError, nothing is
  // overwritten) and writes the 16-byte file header.
  ChunkFileWriter(std::string path, const char (&magic)[8], std::uint32_t version, std::uint32_t camera_count,
                  std::size_t reserve_payload_bytes);
  // Closes the file without writing the pending chunk (its owner decides that).
  ~ChunkFileWriter();
  ChunkFileWriter(const ChunkFileWriter&) = delete;
  ChunkFileWriter& operator=(const ChunkFileWriter&) = delete;

  // Room for `bytes` more payload bytes at the end of the pending chunk; valid until the
  // next append. The caller fills all of it.
  char* append(std::size_t bytes);
  void countRecords(std::uint32_t records) { pending_records_ += records; }
  std::size_t pendingBytes() const { return used_ - kChunkHeaderBytes; }
  std::uint32_t pendingRecords() const { return pending_records_; }

  // Writes the pending chunk, header and payload, in one write(2) (retried only for a
  // short write); nothing when it is empty. No fsync. Throws TakeError; after a
  // failure the file is cut back to its last whole chunk and every later call throws.
  void writeChunk();
  // writeChunk, fsync, close. Throws TakeError. A second call does nothing.
  void close();
  // Closes and deletes the file (the owner's construction failed).
  void discard();

  bool isOpen() const { return fd_ >= 0; }
  bool failed() const { return failed_; }
  std::uint32_t chunksWritten() const { return next_index_; }
  std::uint64_t fileBytes() const { return file_bytes_; }
  const std::string& path() const { return path_; }

 private:
  void checkWritable() const;
  std::string path_;
  int fd_ = -1;
  bool failed_ = false;
  std::vector<char> buffer_;  // chunk header space, then the payload
  std::size_t used_ = kChunkHeaderBytes;
  std::uint32_t pending_records_ = 0;
  std::uint32_t next_index_ = 0;
  std::uint64_t file_bytes_ = 0;
};

// An intact chunk as read.
struct Chunk {
  std::uint32_t index = 0;
  std::uint64_t offset = 0;  // of its header in the file; the payload starts 24 bytes later
  std::uint32_t record_count = 0;
  std::vector<char> payload;  // reused from chunk to chunk
  std::uint64_t payloadOffset() const { return offset + kChunkHeaderBytes; }
};

// Reads a chunked file front to back with pread (random access for the resync scan).
//
// Strict (tolerate_damage false): next() throws TakeError "PATH: chunk K at byte B:
// field 'F': what" for anything wrong except a final chunk cut short (the file ends
// inside its header, with the bytes present agreeing with one, or inside its payload),
// which ends the file with truncatedTail() and a damage entry.
// Tolerant: a chunk whose payload CRC fails is skipped by its (CRC-checked) length; a
// bad header is skipped by scanning for the next "CHNK" whose header CRC checks; an
// out-of-sequence index is reported and the chunk read. Each is a damage entry.
class ChunkFileReader {
 public:
  // Opens the file; throws TakeError "PATH: cannot open (...)". The file header is
  // the caller's to check (header()).
  ChunkFileReader(std::string path, bool tolerate_damage);
  ~ChunkFileReader();
  ChunkFileReader(const ChunkFileReader&) = delete;
  ChunkFileReader& operator=(const ChunkFileReader&) = delete;

  std::uint64_t fileSize() const { return size_; }
  // The first min(16, file size) bytes.
  std::span<const char> header() const { return {header_, header_bytes_}; }

  // The next intact chunk; false at the end of the file.
  bool next(Chunk* chunk);

  // For the caller's own check of a chunk's content: throws (strict) or records the
  // chunk as damaged, all of it skipped (tolerant). `offset` is the field's place in
  // the file; `what` names the field: "field 'camera index': 9 is out of range ...".
  void contentDamage(const Chunk& chunk, std::uint64_t offset, const std::string& what);
  [[noreturn]] void fail(std::uint32_t chunk_index, std::uint64_t offset, const std::string& what) const;

  bool tolerant() const { return tolerant_; }
  bool truncatedTail() const { return truncated_tail_; }
  const std::vector<TakeDamage>& damage() const { return damage_; }
  const std::string& path() const { return path_; }

 private:
  void damaged(std::uint32_t chunk_index, std::uint64_t offset, const std::string& what, std::uint64_t skipped);
  bool readAt(std::uint64_t offset, char* out, std::size_t bytes) const;
  std::uint64_t findNextHeader(std::uint64_t from) const;  // size_ when none
  std::string path_;
  bool tolerant_ = false;
  int fd_ = -1;
  std::uint64_t size_ = 0;
  char header_[kChunkFileHeaderBytes] = {};
  std::size_t header_bytes_ = 0;
  std::uint64_t pos_ = kChunkFileHeaderBytes;
  std::uint32_t expected_index_ = 0;
  bool resynced_ = false;
  bool done_ = false;
  bool truncated_tail_ = false;
  std::vector<TakeDamage> damage_;
};

}  // namespace mocap::formats
