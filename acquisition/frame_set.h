// A frame set as the capture engine hands it to the pipeline: one frame per camera of
// one moment of the rig (or fewer: a partial set), each with its blobs, and the host
// time at which the set passed each stage.
#pragma once

#include <atomic>
#include <cstdint>
#include <vector>

#include "acquisition/blob.h"
#include "drivers/frame_buffer.h"

namespace mocap::acquisition {

// Per-frame flags (recorded with the frame's centroids).
enum FrameFlags : std::uint8_t {
  kFrameImplausibleTimestamp = 1,  // its device timestamp failed ClockSync's check
  kFrameUnaligned = 2,             // (engine internal) outside the tolerance of its time slot
};

// Host CLOCK_MONOTONIC nanoseconds at which the set passed each stage; 0 = not reached.
struct StageTimes {
  std::int64_t exposure_ns = 0;       // the set's exposure, device clocks mapped to the host's
  std::int64_t received_ns = 0;       // its last frame arrived (driver's host timestamp)
  std::int64_t assembled_ns = 0;      // the set was closed
  std::int64_t detected_ns = 0;       // blobs of every frame done (2D)
  std::int64_t reconstructed_ns = 0;  // 3D markers done (set by the pipeline)
  std::int64_t fitted_ns = 0;         // tracking and on-line fit done (set by the pipeline)
};

struct SetFrame {
  const drivers::FrameBuffer* buffer = nullptr;  // null: the camera is missing from the set
  drivers::FrameMetadata metadata;               // a copy (valid where buffer was set)
  std::uint8_t flags = 0;                        // FrameFlags
  std::int64_t exposure_host_ns = 0;             // its device timestamp on the host clock
  bool detected = false;                         // blobs below were measured (status Success)
  std::vector<Blob> blobs;                       // after the camera's mask
};

enum class DropReason : std::uint8_t {
  Backpressure = 0,  // processing was behind: the queue of sets was full
  NoFreeSet = 1,     // reserved by the take format; the engine's pool cannot run out
  Stopped = 2,       // the capture stopped before the set could be processed
};
std::string_view toString(DropReason r);

// A run of consecutive sets (by sequence) dropped whole, for one reason.
struct DroppedSets {
  std::uint64_t first_sequence = 0;
  std::uint32_t count = 0;
  DropReason reason = DropReason::Backpressure;
  std::uint64_t first_key = 0, last_key = 0;
  std::uint64_t camera_mask = 0;  // cameras whose frames those sets held
};

struct FrameSet {
  std::uint64_t sequence = 0;     // 0, 1, 2, ... over kept and dropped sets
  std::uint64_t key = 0;          // trigger sequence, or time slot
  std::int64_t time_ns = 0;       // exposure on the host clock
  std::uint64_t camera_mask = 0;  // bit c: frames[c] holds a frame
  bool partial = false;           // some camera is missing
  StageTimes times;
  std::vector<SetFrame> frames;   // one per camera, in the engine's camera order
  // Runs of sets dropped just before this one (reported to the pipeline first).
  std::vector<DroppedSets> dropped_before;
  // Engine bookkeeping.
  std::atomic<int> pending{0};
};

// The pipeline's side: called from the engine's pipeline thread, in sequence order
// (dropped runs before the set that follows them). The buffers of `set` are valid
// only during consume(). Exceptions stop the capture (reported by stop()).
class FrameSetConsumer {
 public:
  virtual ~FrameSetConsumer() = default;
  virtual void consume(FrameSet& set) = 0;
  virtual void dropped(const DroppedSets& dropped) = 0;
};

}  // namespace mocap::acquisition
