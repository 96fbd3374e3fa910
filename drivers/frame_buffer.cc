#include "drivers/frame_buffer.h"

#include <cstdlib>
#include <cstring>
#include <ctime>
#include <new>
#include <stdexcept>

namespace mocap::drivers {

std::string_view toString(FrameStatus s) {
  switch (s) {
    case FrameStatus::Success: return "success";
    case FrameStatus::Timeout: return "timeout";
    case FrameStatus::MissingPackets: return "missing-packets";
    case FrameStatus::SizeMismatch: return "size-mismatch";
    case FrameStatus::Corrupt: return "corrupt";
    case FrameStatus::Aborted: return "aborted";
  }
  return "unknown";
}

void FrameBufferPool::FreeDeleter::operator()(std::uint8_t* p) const { std::free(p); }

FrameBufferPool::FrameBufferPool(int count, int width, int height, PixelFormat format) {
  if (count < 1 || width < 1 || height < 1)
    throw std::invalid_argument("FrameBufferPool: count, width and height must be >= 1");
  const std::size_t stride =
      (static_cast<std::size_t>(width) * bytesPerPixel(format) + 63) / 64 * 64;
  const std::size_t frame_bytes = stride * static_cast<std::size_t>(height);
  void* p = std::aligned_alloc(64, frame_bytes * static_cast<std::size_t>(count));
  if (!p) throw std::bad_alloc();
  std::memset(p, 0, frame_bytes * static_cast<std::size_t>(count));
  memory_.reset(static_cast<std::uint8_t*>(p));
  buffers_.resize(static_cast<std::size_t>(count));
  for (int i = 0; i < count; ++i) {
    FrameBuffer& b = buffers_[static_cast<std::size_t>(i)];
    b.index_ = i;
    b.capacity_bytes_ = frame_bytes;
    b.image_ = MutableImageView{memory_.get() + frame_bytes * static_cast<std::size_t>(i), width,
                                height, static_cast<std::ptrdiff_t>(stride), format};
  }
}

std::int64_t hostNowNs() {
  timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<std::int64_t>(ts.tv_sec) * 1000000000 + ts.tv_nsec;
}

}  // namespace mocap::drivers
