#include "formats/chunk_file.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <utility>

namespace mocap::formats {
namespace {

// Slicing-by-8 (Kounavis and Berry, "A Systematic Approach to Building High
// Performance Software-Based CRC Generators", ISCC 2005): table[k][b] is the CRC
// of byte b followed by k zero bytes, so eight bytes are folded per step; the same
// CRC as the one-table loop, several times faster on raw frames.
using CrcTables = std::array<std::array<std::uint32_t, 256>, 8>;
constexpr CrcTables makeCrcTables() {
  CrcTables t{};
  for (std::uint32_t n = 0; n < 256; ++n) {
    std::uint32_t c = n;
    for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
    t[0][n] = c;
  }
  for (std::uint32_t n = 0; n < 256; ++n)
    for (int k = 1; k < 8; ++k) t[k][n] = (t[k - 1][n] >> 8) ^ t[0][t[k - 1][n] & 0xFFu];
  return t;
}
constexpr CrcTables kCrc = makeCrcTables();

std::string hex32(std::uint32_t v) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "0x%08X", v);
  return buf;
}

// Offsets inside a chunk header.
constexpr std::size_t kOffMagic = 0, kOffIndex = 4, kOffPayloadBytes = 8, kOffRecords = 12, kOffPayloadCrc = 16,
                      kOffHeaderCrc = 20;

bool headerChecks(const char* h) {
  return getLE<std::uint32_t>(h + kOffMagic) == kChunkMagic &&
         getLE<std::uint32_t>(h + kOffHeaderCrc) == crc32(h, kOffHeaderCrc);
}

}  // namespace

std::uint32_t crc32(const void* data, std::size_t bytes, std::uint32_t crc) {
  const auto* p = static_cast<const unsigned char*>(data);
  crc = ~crc;
  for (; bytes >= 8; bytes -= 8, p += 8) {
    // Assembled byte by byte: any alignment, any host byte order.
    const std::uint32_t lo = crc ^ (std::uint32_t{p[0]} | std::uint32_t{p[1]} << 8 | std::uint32_t{p[2]} << 16 |
                                    std::uint32_t{p[3]} << 24);
    crc = kCrc[7][lo & 0xFFu] ^ kCrc[6][(lo >> 8) & 0xFFu] ^ kCrc[5][(lo >> 16) & 0xFFu] ^ kCrc[4][lo >> 24] ^
          kCrc[3][p[4]] ^ kCrc[2][p[5]] ^ kCrc[1][p[6]] ^ kCrc[0][p[7]];
  }
  for (; bytes > 0; --bytes, ++p) crc = kCrc[0][(crc ^ *p) & 0xFFu] ^ (crc >> 8);
  return ~crc;
}

std::string toString(const TakeDamage& d) {
  return "chunk " + std::to_string(d.chunk_index) + " at byte " + std::to_string(d.byte_offset) + ": " + d.what +
         " (" + std::to_string(d.bytes_skipped) + " bytes skipped)";
}

// ---------------------------------------------------------------------------------
// Writer

ChunkFileWriter::ChunkFileWriter(std::string path, const char (&magic)[8], std::uint32_t version,
                                 std::uint32_t camera_count, std::size_t reserve_payload_bytes)
    : path_(std::move(path)) {
  fd_ = ::open(path_.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  if (fd_ < 0) {
    const int err = errno;
    if (err == EEXIST) throw TakeError(path_ + ": already exists; refusing to overwrite a recorded take");
    throw TakeError(path_ + ": cannot create: " + std::strerror(err));
  }
  buffer_.resize(kChunkHeaderBytes + reserve_payload_bytes);
  char header[kChunkFileHeaderBytes];
  std::memcpy(header, magic, 8);
  putLE<std::uint32_t>(header + 8, version);
  putLE<std::uint32_t>(header + 12, camera_count);
  if (::write(fd_, header, sizeof header) != static_cast<ssize_t>(sizeof header)) {
    const int err = errno;
    discard();
    throw TakeError(path_ + ": cannot write the file header: " + std::strerror(err));
  }
  file_bytes_ = sizeof header;
}

ChunkFileWriter::~ChunkFileWriter() {
  if (fd_ >= 0) ::close(fd_);
}

char* ChunkFileWriter::append(std::size_t bytes) {
  if (used_ + bytes > buffer_.size()) buffer_.resize(std::max(used_ + bytes, 2 * buffer_.size()));
  char* p = buffer_.data() + used_;
  used_ += bytes;
  return p;
}

void ChunkFileWriter::checkWritable() const {
  if (fd_ < 0) throw TakeError(path_ + ": write after close");
  if (failed_)
    throw TakeError(path_ + ": an earlier write failed; the file ends after chunk " +
                    std::to_string(static_cast<std::int64_t>(next_index_) - 1));
}

void ChunkFileWriter::writeChunk() {
  checkWritable();
  if (used_ == kChunkHeaderBytes) return;
  const std::size_t payload = used_ - kChunkHeaderBytes;
  if (payload > 0xFFFFFFFFu) {
    failed_ = true;
    throw TakeError(path_ + ": chunk " + std::to_string(next_index_) + ": a payload of " + std::to_string(payload) +
                    " bytes does not fit the u32 length");
  }
  char* h = buffer_.data();
  putLE<std::uint32_t>(h + kOffMagic, kChunkMagic);
  putLE<std::uint32_t>(h + kOffIndex, next_index_);
  putLE<std::uint32_t>(h + kOffPayloadBytes, static_cast<std::uint32_t>(payload));
  putLE<std::uint32_t>(h + kOffRecords, pending_records_);
  putLE<std::uint32_t>(h + kOffPayloadCrc, crc32(h + kChunkHeaderBytes, payload));
  putLE<std::uint32_t>(h + kOffHeaderCrc, crc32(h, kOffHeaderCrc));
  std::size_t done = 0;
  while (done < used_) {
    const ssize_t n = ::write(fd_, h + done, used_ - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const int err = n < 0 ? errno : ENOSPC;
      failed_ = true;
      // Cut the file back to its last whole chunk. Best effort: if that fails too, the
      // reader reports the partial chunk as a truncated tail.
      if (done > 0) (void)!::ftruncate(fd_, static_cast<off_t>(file_bytes_));
      throw TakeError(path_ + ": cannot write chunk " + std::to_string(next_index_) + ": " + std::strerror(err));
    }
    done += static_cast<std::size_t>(n);
  }
  file_bytes_ += used_;
  ++next_index_;
  used_ = kChunkHeaderBytes;
  pending_records_ = 0;
}

void ChunkFileWriter::close() {
  if (fd_ < 0) return;
  if (failed_) {
    ::close(fd_);
    fd_ = -1;
    throw TakeError(path_ + ": closed after a failed write; the file ends after chunk " +
                    std::to_string(static_cast<std::int64_t>(next_index_) - 1));
  }
  try {
    writeChunk();
  } catch (...) {
    ::close(fd_);
    fd_ = -1;
    throw;
  }
  // The one fsync of the file: a chunk written before it survives a kill -9 in the
  // page cache; only a power loss needs it on the disk, and that is out of scope
  // while recording (an fsync per chunk would stall the engine's writer thread).
  if (::fsync(fd_) != 0) {
    const int err = errno;
    ::close(fd_);
    fd_ = -1;
    throw TakeError(path_ + ": cannot fsync: " + std::strerror(err));
  }
  if (::close(fd_) != 0) {
    fd_ = -1;
    throw TakeError(path_ + ": cannot close: " + std::strerror(errno));
  }
  fd_ = -1;
}

void ChunkFileWriter::discard() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
  ::unlink(path_.c_str());
}

// ---------------------------------------------------------------------------------
// Reader

ChunkFileReader::ChunkFileReader(std::string path, bool tolerate_damage)
    : path_(std::move(path)), tolerant_(tolerate_damage) {
  fd_ = ::open(path_.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd_ < 0) throw TakeError(path_ + ": cannot open (" + std::strerror(errno) + ")");
  struct stat st {};
  if (::fstat(fd_, &st) != 0) {
    const int err = errno;
    ::close(fd_);
    throw TakeError(path_ + ": cannot open (" + std::strerror(err) + ")");
  }
  size_ = static_cast<std::uint64_t>(st.st_size);
  header_bytes_ = static_cast<std::size_t>(std::min<std::uint64_t>(size_, kChunkFileHeaderBytes));
  if (!readAt(0, header_, header_bytes_)) {
    ::close(fd_);
    throw TakeError(path_ + ": cannot read the file header");
  }
}

ChunkFileReader::~ChunkFileReader() {
  if (fd_ >= 0) ::close(fd_);
}

bool ChunkFileReader::readAt(std::uint64_t offset, char* out, std::size_t bytes) const {
  std::size_t done = 0;
  while (done < bytes) {
    const ssize_t n = ::pread(fd_, out + done, bytes - done, static_cast<off_t>(offset + done));
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return false;
    done += static_cast<std::size_t>(n);
  }
  return true;
}

void ChunkFileReader::fail(std::uint32_t chunk_index, std::uint64_t offset, const std::string& what) const {
  throw TakeError(path_ + ": chunk " + std::to_string(chunk_index) + " at byte " + std::to_string(offset) + ": " + what);
}

void ChunkFileReader::damaged(std::uint32_t chunk_index, std::uint64_t offset, const std::string& what,
                              std::uint64_t skipped) {
  damage_.push_back(TakeDamage{chunk_index, offset, what, skipped});
}

void ChunkFileReader::contentDamage(const Chunk& chunk, std::uint64_t offset, const std::string& what) {
  if (!tolerant_) fail(chunk.index, offset, what);
  damaged(chunk.index, offset, what + "; the chunk's " + std::to_string(chunk.record_count) + " records are dropped",
          kChunkHeaderBytes + chunk.payload.size());
}

std::uint64_t ChunkFileReader::findNextHeader(std::uint64_t from) const {
  constexpr std::size_t kBlock = 64 * 1024;
  std::vector<char> buf(kBlock + kChunkHeaderBytes - 1);
  for (std::uint64_t off = from; off + kChunkHeaderBytes <= size_; off += kBlock) {
    const std::size_t n = static_cast<std::size_t>(std::min<std::uint64_t>(buf.size(), size_ - off));
    if (!readAt(off, buf.data(), n)) return size_;
    for (std::size_t i = 0; i < kBlock && i + kChunkHeaderBytes <= n; ++i)
      if (buf[i] == 'C' && headerChecks(buf.data() + i)) return off + i;
  }
  return size_;
}

bool ChunkFileReader::next(Chunk* chunk) {
  while (!done_) {
    const std::uint64_t pos = pos_;
    const std::uint64_t remaining = size_ - pos;
    if (remaining == 0) break;
    char h[kChunkHeaderBytes];
    if (remaining < kChunkHeaderBytes) {
      // Cut short inside a header, or garbage after the last chunk: the bytes present
      // must agree with a header (its magic, its index).
      const std::size_t n = static_cast<std::size_t>(remaining);
      if (!readAt(pos, h, n)) fail(expected_index_, pos, "the file ended early while it was being read");
      char magic[4];
      putLE<std::uint32_t>(magic, kChunkMagic);
      const bool magic_ok = std::memcmp(h, magic, std::min<std::size_t>(n, 4)) == 0;
      const bool index_ok = resynced_ || n < kOffIndex + 4 || getLE<std::uint32_t>(h + kOffIndex) == expected_index_;
      done_ = true;
      if (magic_ok && index_ok) {
        truncated_tail_ = true;
        damaged(expected_index_, pos,
                "the file ends " + std::to_string(n) + " bytes into the chunk's 24-byte header (a write cut short)", n);
        break;
      }
      const std::string what = !magic_ok ? "field 'magic': expected \"CHNK\" at the start of a chunk; the last " +
                                               std::to_string(n) + " bytes of the file are not a chunk"
                                         : "field 'chunk index': " + std::to_string(getLE<std::uint32_t>(h + kOffIndex)) +
                                               ", expected " + std::to_string(expected_index_);
      if (!tolerant_) fail(expected_index_, pos, what);
      damaged(expected_index_, pos, what, n);
      break;
    }
    if (!readAt(pos, h, sizeof h)) fail(expected_index_, pos, "the file ended early while it was being read");

    const std::uint32_t magic = getLE<std::uint32_t>(h + kOffMagic);
    const std::uint32_t stored_header_crc = getLE<std::uint32_t>(h + kOffHeaderCrc);
    const std::uint32_t header_crc = crc32(h, kOffHeaderCrc);
    if (magic != kChunkMagic || stored_header_crc != header_crc) {
      const std::string what =
          magic != kChunkMagic
              ? "field 'magic': expected \"CHNK\" (0x4B4E4843), found " + hex32(magic)
              : "field 'header CRC-32': the header's 20 bytes give " + hex32(header_crc) + ", the header stores " +
                    hex32(stored_header_crc);
      if (!tolerant_) fail(expected_index_, pos, what);
      const std::uint64_t next_header = findNextHeader(pos + 1);
      damaged(expected_index_, pos, what + "; resynchronised at the next chunk header", next_header - pos);
      pos_ = next_header;
      resynced_ = true;
      continue;
    }

    const std::uint32_t index = getLE<std::uint32_t>(h + kOffIndex);
    const std::uint32_t payload_bytes = getLE<std::uint32_t>(h + kOffPayloadBytes);
    if (payload_bytes > remaining - kChunkHeaderBytes) {
      // The header checks, so its length is what the writer meant: the file was cut
      // short inside this chunk's payload.
      truncated_tail_ = true;
      done_ = true;
      damaged(index, pos,
              "the file ends " + std::to_string(remaining - kChunkHeaderBytes) + " bytes into the chunk's " +
                  std::to_string(payload_bytes) + "-byte payload (a write cut short)",
              remaining);
      break;
    }
    if (index != expected_index_ && !resynced_) {
      const std::string what = "field 'chunk index': " + std::to_string(index) + ", expected " +
                               std::to_string(expected_index_) + " (a chunk is missing or repeated)";
      if (!tolerant_) fail(expected_index_, pos, what);
      damaged(expected_index_, pos, what, 0);
    }
    resynced_ = false;
    expected_index_ = index + 1;
    pos_ = pos + kChunkHeaderBytes + payload_bytes;

    chunk->payload.resize(payload_bytes);
    if (!readAt(pos + kChunkHeaderBytes, chunk->payload.data(), payload_bytes))
      fail(index, pos + kChunkHeaderBytes, "the file ended early while it was being read");
    const std::uint32_t stored_crc = getLE<std::uint32_t>(h + kOffPayloadCrc);
    const std::uint32_t payload_crc = crc32(chunk->payload.data(), payload_bytes);
    if (payload_crc != stored_crc) {
      const std::string what = "field 'payload CRC-32': payload CRC-32 " + hex32(payload_crc) +
                               " does not match the header's " + hex32(stored_crc);
      if (!tolerant_) fail(index, pos, what);
      damaged(index, pos, what, kChunkHeaderBytes + payload_bytes);
      continue;
    }
    chunk->index = index;
    chunk->offset = pos;
    chunk->record_count = getLE<std::uint32_t>(h + kOffRecords);
    return true;
  }
  done_ = true;
  return false;
}

}  // namespace mocap::formats
