#include "formats/centroid_recording.h"

#include <algorithm>
#include <array>
#include <bit>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <limits>
#include <nlohmann/json.hpp>
#include <set>
#include <utility>

namespace mocap::formats {
namespace {

namespace fs = std::filesystem;

constexpr char kFileMagic[8] = {'M', 'O', 'C', 'A', 'P', 'C', 'E', 'N'};
constexpr std::uint32_t kRecordMagic = 0x43454E54;  // "TNEC" in file order
constexpr std::size_t kFileHeaderBytes = 16;
constexpr std::size_t kRecordHeaderBytes = 44;
constexpr std::size_t kCentroidBytes = 24;
constexpr const char* kTakeFormatTag = "mocaprig-take";

// Offsets of the fields inside a record header, for decoding and for error messages.
constexpr std::size_t kOffMagic = 0, kOffCamera = 4, kOffStatus = 6, kOffReserved = 7, kOffFrameId = 8,
                      kOffTrigger = 16, kOffDeviceTs = 24, kOffHostTs = 32, kOffCount = 40;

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

std::string takeJsonPath(const std::string& dir) { return (fs::path(dir) / "take.json").string(); }
std::string centroidsPath(const std::string& dir) { return (fs::path(dir) / "centroids.bin").string(); }

std::string nowUtc() {
  const std::time_t now = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&now, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return buf;
}

void validateInfo(const std::string& where, const TakeInfo& info) {
  if (!(std::isfinite(info.frame_rate_hz) && info.frame_rate_hz > 0))
    throw TakeError(where + ": field 'frame_rate_hz': expected a frame rate > 0 Hz");
  if (info.cameras.empty()) throw TakeError(where + ": field 'cameras': expected at least one camera");
  if (info.cameras.size() > std::numeric_limits<std::uint16_t>::max() + std::size_t{1})
    throw TakeError(where + ": field 'cameras': at most 65536 cameras fit the u16 camera index");
  std::set<std::string> names;
  for (std::size_t i = 0; i < info.cameras.size(); ++i) {
    const TakeCamera& c = info.cameras[i];
    const std::string field = where + ": field 'cameras[" + std::to_string(i) + "].";
    if (c.name.empty()) throw TakeError(field + "name': expected a non-empty camera name");
    if (!names.insert(c.name).second)
      throw TakeError(field + "name': expected a unique camera name, '" + c.name + "' is used twice");
    if (c.width < 0) throw TakeError(field + "width': expected a width >= 0 px (0 = unknown)");
    if (c.height < 0) throw TakeError(field + "height': expected a height >= 0 px (0 = unknown)");
  }
}

// Creates PATH, failing when it exists ("x": C11 exclusive create), so that two
// writers racing for one folder cannot both win.
void createExclusive(const std::string& path, const std::string& contents) {
  std::FILE* f = std::fopen(path.c_str(), "wbx");
  if (!f) {
    const int err = errno;
    if (err == EEXIST) throw TakeError(path + ": already exists; refusing to overwrite a recorded take");
    throw TakeError(path + ": cannot create: " + std::strerror(err));
  }
  const bool ok = std::fwrite(contents.data(), 1, contents.size(), f) == contents.size();
  if (std::fclose(f) != 0 || !ok) {
    std::error_code ec;
    fs::remove(path, ec);
    throw TakeError(path + ": cannot write");
  }
}

}  // namespace

// ---------------------------------------------------------------------------------
// Writer

CentroidRecordingWriter::CentroidRecordingWriter(const std::string& take_dir, TakeInfo info)
    : path_(centroidsPath(take_dir)) {
  const std::string json_path = takeJsonPath(take_dir);
  validateInfo(json_path, info);
  std::error_code ec;
  for (const std::string& p : {json_path, path_})
    if (fs::exists(p, ec))
      throw TakeError(take_dir + ": already holds a take (" + p + " exists); refusing to overwrite it");
  fs::create_directories(take_dir, ec);
  if (ec) throw TakeError(take_dir + ": cannot create the take folder: " + ec.message());
  if (info.created_utc.empty()) info.created_utc = nowUtc();

  nlohmann::ordered_json j;
  j["format"] = kTakeFormatTag;
  j["version"] = kTakeVersion;
  j["kind"] = info.kind;
  j["frame_rate_hz"] = info.frame_rate_hz;
  j["created_utc"] = info.created_utc;
  j["cameras"] = nlohmann::ordered_json::array();
  for (const TakeCamera& c : info.cameras)
    j["cameras"].push_back({{"name", c.name}, {"backend_id", c.backend_id}, {"width", c.width}, {"height", c.height}});
  j["notes"] = nlohmann::ordered_json::object();

  // centroids.bin first: once it exists the folder is ours; take.json, written
  // second, is removed again if the recording file cannot be opened.
  camera_count_ = static_cast<int>(info.cameras.size());
  char header[kFileHeaderBytes];
  std::memcpy(header, kFileMagic, sizeof kFileMagic);
  putLE<std::uint32_t>(header + 8, static_cast<std::uint32_t>(kTakeVersion));
  putLE<std::uint32_t>(header + 12, static_cast<std::uint32_t>(camera_count_));
  createExclusive(path_, std::string(header, sizeof header));
  try {
    createExclusive(json_path, j.dump(2) + "\n");
  } catch (...) {
    fs::remove(path_, ec);
    throw;
  }
  out_.open(path_, std::ios::binary | std::ios::out | std::ios::app);
  if (!out_) {
    fs::remove(path_, ec);
    fs::remove(json_path, ec);
    throw TakeError(path_ + ": cannot open for appending records");
  }
}

CentroidRecordingWriter::~CentroidRecordingWriter() {
  if (out_.is_open()) out_.close();  // every record is already flushed; nothing to report
}

void CentroidRecordingWriter::write(const CentroidRecord& record) {
  if (!out_.is_open()) throw TakeError(path_ + ": write after close");
  if (!out_) throw TakeError(path_ + ": an earlier write failed; the take ends at record " + std::to_string(records_));
  if (record.camera < 0 || record.camera >= camera_count_)
    throw TakeError(path_ + ": record " + std::to_string(records_) + ": field 'camera index': " +
                    std::to_string(record.camera) + " is out of range (the take has " + std::to_string(camera_count_) +
                    " cameras)");
  if (record.centroids.size() > std::numeric_limits<std::uint32_t>::max())
    throw TakeError(path_ + ": record " + std::to_string(records_) + ": field 'centroid count': too many centroids");
  // The reader refuses non-finite coordinates; refusing them here keeps one bad
  // centroid from making the whole take unreadable.
  for (std::size_t i = 0; i < record.centroids.size(); ++i)
    if (!std::isfinite(record.centroids[i].x_px) || !std::isfinite(record.centroids[i].y_px))
      throw TakeError(path_ + ": record " + std::to_string(records_) + ": centroid " + std::to_string(i) +
                      ": field 'x_px/y_px': expected finite pixel coordinates");

  const std::size_t bytes = kRecordHeaderBytes + kCentroidBytes * record.centroids.size();
  if (scratch_.size() < bytes) scratch_.resize(bytes);
  char* p = scratch_.data();
  putLE<std::uint32_t>(p + kOffMagic, kRecordMagic);
  putLE<std::uint16_t>(p + kOffCamera, static_cast<std::uint16_t>(record.camera));
  p[kOffStatus] = static_cast<char>(record.status);
  p[kOffReserved] = 0;
  putLE<std::uint64_t>(p + kOffFrameId, record.frame_id);
  putLE<std::uint64_t>(p + kOffTrigger, record.trigger_sequence);
  putLE<std::uint64_t>(p + kOffDeviceTs, static_cast<std::uint64_t>(record.device_timestamp_ns));
  putLE<std::uint64_t>(p + kOffHostTs, static_cast<std::uint64_t>(record.host_timestamp_ns));
  putLE<std::uint32_t>(p + kOffCount, static_cast<std::uint32_t>(record.centroids.size()));
  p += kRecordHeaderBytes;
  for (const RecordedCentroid& c : record.centroids) {
    putLE<std::uint64_t>(p, std::bit_cast<std::uint64_t>(c.x_px));
    putLE<std::uint64_t>(p + 8, std::bit_cast<std::uint64_t>(c.y_px));
    putLE<std::uint32_t>(p + 16, std::bit_cast<std::uint32_t>(c.area_px));
    putLE<std::uint32_t>(p + 20, std::bit_cast<std::uint32_t>(c.intensity));
    p += kCentroidBytes;
  }
  out_.write(scratch_.data(), static_cast<std::streamsize>(bytes));
  out_.flush();
  if (!out_) throw TakeError(path_ + ": cannot write record " + std::to_string(records_));
  ++records_;
}

void CentroidRecordingWriter::close() {
  if (!out_.is_open()) return;
  out_.close();
  if (out_.fail()) throw TakeError(path_ + ": error closing the recording");
}

// ---------------------------------------------------------------------------------
// Reader

namespace {

using Json = nlohmann::json;

TakeInfo parseTakeJson(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw TakeError(path + ": cannot open (" + (fs::exists(path) ? "unreadable" : "no such file") + ")");
  Json j;
  try {
    j = Json::parse(in);
  } catch (const Json::exception& e) {
    throw TakeError(path + ": not valid JSON: " + e.what());
  }
  auto fail = [&](const std::string& field, const std::string& expected) -> void {
    throw TakeError(path + ": field '" + field + "': " + expected);
  };
  if (!j.is_object()) fail("(top level)", "expected an object with format, version, kind, cameras");
  auto need = [&](const Json& parent, const std::string& key, const std::string& field,
                  const std::string& expected) -> const Json& {
    const auto it = parent.find(key);
    if (it == parent.end()) fail(field, "missing (expected " + expected + ")");
    return *it;
  };
  auto string = [&](const Json& parent, const std::string& key, const std::string& field) {
    const Json& v = need(parent, key, field, "a string");
    if (!v.is_string()) fail(field, "expected a string");
    return v.get<std::string>();
  };
  auto integer = [&](const Json& parent, const std::string& key, const std::string& field,
                     const std::string& expected) {
    const Json& v = need(parent, key, field, expected);
    if (!v.is_number_integer() || v.get<std::int64_t>() < std::numeric_limits<int>::min() ||
        v.get<std::int64_t>() > std::numeric_limits<int>::max())
      fail(field, "expected " + expected);
    return static_cast<int>(v.get<std::int64_t>());
  };

  const std::string format = string(j, "format", "format");
  if (format != kTakeFormatTag) fail("format", std::string("expected \"") + kTakeFormatTag + "\", got \"" + format + "\"");
  const int version = integer(j, "version", "version", "an integer version");
  if (version != kTakeVersion)
    fail("version", "unsupported version " + std::to_string(version) + " (this build reads version " +
                        std::to_string(kTakeVersion) + ")");
  TakeInfo info;
  info.kind = string(j, "kind", "kind");
  const Json& rate = need(j, "frame_rate_hz", "frame_rate_hz", "a frame rate in Hz");
  if (!rate.is_number() || !(rate.get<double>() > 0) || !std::isfinite(rate.get<double>()))
    fail("frame_rate_hz", "expected a frame rate > 0 Hz");
  info.frame_rate_hz = rate.get<double>();
  if (j.contains("created_utc")) info.created_utc = string(j, "created_utc", "created_utc");
  const Json& cameras = need(j, "cameras", "cameras", "a list of cameras");
  if (!cameras.is_array() || cameras.empty()) fail("cameras", "expected a non-empty list of cameras");
  for (std::size_t i = 0; i < cameras.size(); ++i) {
    const std::string field = "cameras[" + std::to_string(i) + "]";
    const Json& c = cameras[i];
    if (!c.is_object()) fail(field, "expected an object with name, backend_id, width, height");
    TakeCamera camera;
    camera.name = string(c, "name", field + ".name");
    if (c.contains("backend_id")) camera.backend_id = string(c, "backend_id", field + ".backend_id");
    camera.width = integer(c, "width", field + ".width", "an integer width in pixels");
    camera.height = integer(c, "height", field + ".height", "an integer height in pixels");
    info.cameras.push_back(std::move(camera));
  }
  validateInfo(path, info);
  return info;
}

// Reads centroids.bin through a buffer of its own (one pass, no per-field stream
// calls), so a take of any length reads in time linear in its size.
class ChunkReader {
 public:
  explicit ChunkReader(const std::string& path) : in_(path, std::ios::binary) {}
  bool ok() const { return static_cast<bool>(in_.is_open()); }

  // Copies up to n bytes into out; returns how many were available.
  std::size_t read(char* out, std::size_t n) {
    std::size_t done = 0;
    while (done < n) {
      if (pos_ == end_ && !refill()) break;
      const std::size_t take = std::min(n - done, end_ - pos_);
      std::memcpy(out + done, buf_.data() + pos_, take);
      pos_ += take;
      done += take;
    }
    offset_ += done;
    return done;
  }
  std::uint64_t offset() const { return offset_; }

 private:
  bool refill() {
    if (!in_) return false;
    in_.read(buf_.data(), static_cast<std::streamsize>(buf_.size()));
    pos_ = 0;
    end_ = static_cast<std::size_t>(in_.gcount());
    return end_ > 0;
  }
  std::ifstream in_;
  std::vector<char> buf_ = std::vector<char>(std::size_t{1} << 20);
  std::size_t pos_ = 0, end_ = 0;
  std::uint64_t offset_ = 0;
};

}  // namespace

CentroidTake readCentroidTake(const std::string& take_dir) {
  CentroidTake take;
  take.info = parseTakeJson(takeJsonPath(take_dir));
  const std::string path = centroidsPath(take_dir);
  std::error_code ec;
  const std::uintmax_t file_size = fs::file_size(path, ec);
  if (ec) throw TakeError(path + ": cannot open (" + ec.message() + ")");
  ChunkReader in(path);
  if (!in.ok()) throw TakeError(path + ": cannot open");
  auto fail = [&](std::uint64_t offset, const std::string& field, const std::string& what) -> void {
    throw TakeError(path + ": byte " + std::to_string(offset) + ": field '" + field + "': " + what);
  };

  char header[kFileHeaderBytes];
  const std::size_t got = in.read(header, sizeof header);
  if (got < sizeof header)
    fail(0, "header", "the file is " + std::to_string(got) + " bytes, shorter than its 16-byte header");
  if (std::memcmp(header, kFileMagic, sizeof kFileMagic) != 0)
    fail(0, "magic", "expected \"MOCAPCEN\" (not a centroid recording)");
  const std::uint32_t version = getLE<std::uint32_t>(header + 8);
  if (version != static_cast<std::uint32_t>(kTakeVersion))
    fail(8, "version", "unsupported version " + std::to_string(version) + " (this build reads version " +
                           std::to_string(kTakeVersion) + ")");
  const std::uint32_t camera_count = getLE<std::uint32_t>(header + 12);
  if (camera_count != take.info.cameras.size())
    fail(12, "camera_count", std::to_string(camera_count) + " cameras, but take.json lists " +
                                 std::to_string(take.info.cameras.size()));

  char rec[kRecordHeaderBytes];
  std::vector<char> body;
  for (;;) {
    const std::uint64_t start = in.offset();
    const std::size_t n_head = in.read(rec, sizeof rec);
    if (n_head == 0) break;  // a clean end
    // Check every field of the header that is present, so that garbage at the end is
    // an error and only a cut-short record counts as a truncated tail.
    unsigned char magic_bytes[4];
    putLE<std::uint32_t>(reinterpret_cast<char*>(magic_bytes), kRecordMagic);
    if (std::memcmp(rec, magic_bytes, std::min<std::size_t>(n_head, 4)) != 0)
      fail(start + kOffMagic, "record magic",
           "expected 0x43454E54 (\"TNEC\") at the start of record " + std::to_string(take.records.size()));
    if (n_head >= kOffCamera + 2) {
      const std::uint16_t camera = getLE<std::uint16_t>(rec + kOffCamera);
      if (camera >= camera_count)
        fail(start + kOffCamera, "camera index",
             std::to_string(camera) + " is out of range (the take has " + std::to_string(camera_count) + " cameras)");
    }
    if (n_head > kOffReserved && rec[kOffReserved] != 0)
      fail(start + kOffReserved, "reserved", "expected 0");
    if (n_head < sizeof rec) {
      take.truncated_tail = true;
      break;
    }
    const std::uint32_t count = getLE<std::uint32_t>(rec + kOffCount);
    const std::uint64_t body_bytes = std::uint64_t{count} * kCentroidBytes;
    const std::uint64_t remaining = file_size - in.offset();
    if (body_bytes > remaining) {
      // Either the writer was cut off inside this record, or the count is corrupt.
      // A corrupt count in the middle of a take leaves whole records after it: look
      // for a record header where a centroid should begin.
      body.resize(static_cast<std::size_t>(remaining));
      const std::size_t have = in.read(body.data(), body.size());
      for (std::size_t k = 0; k * kCentroidBytes + kRecordHeaderBytes <= have; ++k) {
        const char* q = body.data() + k * kCentroidBytes;
        if (getLE<std::uint32_t>(q + kOffMagic) == kRecordMagic && getLE<std::uint16_t>(q + kOffCamera) < camera_count &&
            q[kOffReserved] == 0)
          fail(start + kOffCount, "centroid count",
               std::to_string(count) + " centroids run past the end of the file, and a record follows at byte " +
                   std::to_string(start + kRecordHeaderBytes + k * kCentroidBytes));
      }
      take.truncated_tail = true;
      break;
    }
    CentroidRecord record;
    record.camera = getLE<std::uint16_t>(rec + kOffCamera);
    record.status = static_cast<std::uint8_t>(rec[kOffStatus]);
    record.frame_id = getLE<std::uint64_t>(rec + kOffFrameId);
    record.trigger_sequence = getLE<std::uint64_t>(rec + kOffTrigger);
    record.device_timestamp_ns = static_cast<std::int64_t>(getLE<std::uint64_t>(rec + kOffDeviceTs));
    record.host_timestamp_ns = static_cast<std::int64_t>(getLE<std::uint64_t>(rec + kOffHostTs));
    body.resize(static_cast<std::size_t>(body_bytes));
    const std::uint64_t body_start = in.offset();
    if (in.read(body.data(), body.size()) != body.size())
      fail(body_start, "centroids", "the file ended early while it was being read");  // it shrank under us
    record.centroids.resize(count);
    for (std::uint32_t i = 0; i < count; ++i) {
      const char* q = body.data() + std::size_t{i} * kCentroidBytes;
      RecordedCentroid& c = record.centroids[i];
      c.x_px = std::bit_cast<double>(getLE<std::uint64_t>(q));
      c.y_px = std::bit_cast<double>(getLE<std::uint64_t>(q + 8));
      c.area_px = std::bit_cast<float>(getLE<std::uint32_t>(q + 16));
      c.intensity = std::bit_cast<float>(getLE<std::uint32_t>(q + 20));
      if (!std::isfinite(c.x_px)) fail(body_start + i * kCentroidBytes, "x_px", "expected a finite pixel coordinate");
      if (!std::isfinite(c.y_px))
        fail(body_start + i * kCentroidBytes + 8, "y_px", "expected a finite pixel coordinate");
    }
    take.records.push_back(std::move(record));
  }
  return take;
}

std::vector<TriggerSet> groupByTrigger(const CentroidTake& take) {
  const std::size_t cameras = take.info.cameras.size();
  std::vector<std::pair<std::uint64_t, int>> good;  // (trigger, record index)
  good.reserve(take.records.size());
  for (std::size_t i = 0; i < take.records.size(); ++i) {
    const CentroidRecord& r = take.records[i];
    if (r.camera < 0 || static_cast<std::size_t>(r.camera) >= cameras)
      throw TakeError("groupByTrigger: record " + std::to_string(i) + ": camera index " + std::to_string(r.camera) +
                      " is out of range (the take has " + std::to_string(cameras) + " cameras)");
    if (r.status == 0) good.emplace_back(r.trigger_sequence, static_cast<int>(i));
  }
  // Stable by record index within a trigger, so a camera with two good records for one
  // trigger keeps its first in file order.
  std::sort(good.begin(), good.end());
  std::vector<TriggerSet> sets;
  for (const auto& [trigger, index] : good) {
    if (sets.empty() || sets.back().trigger_sequence != trigger)
      sets.push_back(TriggerSet{trigger, std::vector<int>(cameras, -1)});
    int& slot = sets.back().record_of_camera[static_cast<std::size_t>(take.records[static_cast<std::size_t>(index)].camera)];
    if (slot < 0) slot = index;
  }
  return sets;
}

}  // namespace mocap::formats
