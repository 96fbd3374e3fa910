// Frame buffers and their pool. A camera allocates its pool once, at configure
// time; the capture path only moves buffers between queues.
#pragma once

#include <cstdint>
#include <memory>
#include <string_view>
#include <vector>

#include "drivers/image.h"

namespace mocap::drivers {

// A frame's problems travel with the frame (Aravis's buffer status), never as an
// exception on the capture thread.
enum class FrameStatus : std::uint8_t {
  Success,         // complete and valid
  Timeout,         // the frame did not complete in time
  MissingPackets,  // part of the payload was lost (GigE Vision packets, USB transfers)
  SizeMismatch,    // payload larger or smaller than the configured image
  Corrupt,         // payload failed validation (headers, checksums)
  Aborted,         // acquisition stopped while the frame was in flight
};
std::string_view toString(FrameStatus s);

struct FrameMetadata {
  FrameStatus status = FrameStatus::Success;
  std::uint64_t frame_id = 0;           // the device's own counter (may wrap, backend-defined)
  std::uint64_t trigger_sequence = 0;   // index of the trigger pulse that exposed it
  std::int64_t device_timestamp_ns = 0; // the device clock at exposure start
  std::int64_t host_timestamp_ns = 0;   // CLOCK_MONOTONIC when the frame was complete
  double exposure_us = 0.0;
  double gain_db = 0.0;
};

class FrameBuffer {
 public:
  int index() const { return index_; }
  const MutableImageView& image() const { return image_; }
  FrameMetadata& metadata() { return metadata_; }
  const FrameMetadata& metadata() const { return metadata_; }
  std::size_t capacityBytes() const { return capacity_bytes_; }

 private:
  friend class FrameBufferPool;
  int index_ = 0;
  MutableImageView image_;
  std::size_t capacity_bytes_ = 0;
  FrameMetadata metadata_;
};

// `count` buffers of one image geometry in one 64-byte-aligned allocation; rows
// are padded to a multiple of 64 bytes so SIMD scans never straddle rows.
class FrameBufferPool {
 public:
  FrameBufferPool(int count, int width, int height, PixelFormat format);
  FrameBufferPool(const FrameBufferPool&) = delete;
  FrameBufferPool& operator=(const FrameBufferPool&) = delete;

  int size() const { return static_cast<int>(buffers_.size()); }
  FrameBuffer* buffer(int i) { return &buffers_[static_cast<std::size_t>(i)]; }

 private:
  struct FreeDeleter {
    void operator()(std::uint8_t* p) const;
  };
  std::unique_ptr<std::uint8_t[], FreeDeleter> memory_;
  std::vector<FrameBuffer> buffers_;
};

// CLOCK_MONOTONIC in nanoseconds: the host clock every frame is stamped with.
std::int64_t hostNowNs();

}  // namespace mocap::drivers
