// The 2D-centroid recording of a take: per camera and frame, the frame id, the device
// timestamp, the rig trigger sequence, the frame's status and its centroids (position,
// area, intensity). It is what calibration reads and what the acquisition engine
// writes for every take.
//
// A take is a folder. centroids.bin holds the records; take.json describes them:
//   { "format": "mocaprig-take", "version": 1, "kind": "wand" | "mask" | "floor" |
//     "subject" | ..., "frame_rate_hz": 120, "created_utc": "...",
//     "cameras": [ {"name": "cam0", "backend_id": "sim:cam0", "width": 1280,
//                   "height": 1024}, ... ],
//     "notes": {...free-form...} }
//
// centroids.bin, little-endian, version 1:
//   header: magic "MOCAPCEN" (8 bytes), u32 version = 1, u32 camera_count
//   records, back to back, each:
//     u32 record_magic 0x43454E54 ("TNEC" in file order), u16 camera index,
//     u8 status (FrameStatus value), u8 reserved 0, u64 frame_id,
//     u64 trigger_sequence, i64 device_timestamp_ns, i64 host_timestamp_ns,
//     u32 centroid count n, then n x { f64 x_px, f64 y_px, f32 area_px,
//     f32 intensity }.
// Records are appended as frames arrive; the writer flushes every record to the OS
// (no fsync), so a take cut short by a crash keeps every complete record. The reader
// stops at a truncated final record, keeps what came before and reports it
// (truncated_tail); anything else wrong (bad magic, version, camera_count different
// from take.json's camera list, camera index out of range, reserved byte not 0, a
// count that runs past the file while whole records follow it, non-finite
// coordinates, a file shorter than its 16-byte header) is an error naming the file,
// the byte offset and the field. A final record counts as truncated when the file
// ends inside it and every field present is valid; bytes after the last record that
// do not begin a record magic are an error.
//
// take.json: backend_id and created_utc are optional on reading; notes is written as
// {} and not read.
#pragma once

#include <cstdint>
#include <fstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Core>

namespace mocap::formats {

inline constexpr int kTakeVersion = 1;

class TakeError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

struct TakeCamera {
  std::string name;
  std::string backend_id;
  int width = 0;
  int height = 0;
};

struct TakeInfo {
  std::string kind;          // wand | mask | floor | subject | ...
  double frame_rate_hz = 0;  // > 0
  std::string created_utc;   // ISO 8601, filled by the writer when empty
  std::vector<TakeCamera> cameras;
};

struct RecordedCentroid {
  double x_px = 0, y_px = 0;
  float area_px = 0, intensity = 0;
};

struct CentroidRecord {
  int camera = 0;
  std::uint8_t status = 0;  // drivers::FrameStatus value; 0 = good
  std::uint64_t frame_id = 0;
  std::uint64_t trigger_sequence = 0;
  std::int64_t device_timestamp_ns = 0;
  std::int64_t host_timestamp_ns = 0;
  std::vector<RecordedCentroid> centroids;
};

// Writes take.json at once and appends records to centroids.bin. Creating a take in
// a folder that already holds a take.json or centroids.bin throws TakeError
// (nothing already recorded is overwritten); the folder is created when absent. The
// info must have frame_rate_hz > 0 and at least one camera, names non-empty and
// unique, width and height >= 0.
class CentroidRecordingWriter {
 public:
  CentroidRecordingWriter(const std::string& take_dir, TakeInfo info);
  ~CentroidRecordingWriter();
  CentroidRecordingWriter(const CentroidRecordingWriter&) = delete;
  CentroidRecordingWriter& operator=(const CentroidRecordingWriter&) = delete;

  // Throws TakeError on a write failure, a camera index out of range or a
  // non-finite x_px / y_px (which the reader would refuse); a refused record writes
  // nothing. After a write failure every later write throws.
  void write(const CentroidRecord& record);
  std::uint64_t records() const { return records_; }
  void close();

 private:
  std::string path_;
  std::ofstream out_;
  int camera_count_ = 0;
  std::uint64_t records_ = 0;
  std::vector<char> scratch_;
};

struct CentroidTake {
  TakeInfo info;
  std::vector<CentroidRecord> records;  // file order
  bool truncated_tail = false;          // a final partial record was dropped
};

// Reads take_dir/take.json and take_dir/centroids.bin; throws TakeError.
CentroidTake readCentroidTake(const std::string& take_dir);

// Records grouped by trigger sequence, ascending: sets[k][c] is camera c's record
// index in take.records for the k-th trigger present, -1 when the camera has no good
// record for it. Records with a non-good status are left out; a camera with two good
// records for one trigger keeps the first in file order. Throws TakeError for a record
// whose camera index is outside take.info.cameras.
struct TriggerSet {
  std::uint64_t trigger_sequence = 0;
  std::vector<int> record_of_camera;
};
std::vector<TriggerSet> groupByTrigger(const CentroidTake& take);

}  // namespace mocap::formats
