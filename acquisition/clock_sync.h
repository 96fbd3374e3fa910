// A camera's clock against the host's: the offset and drift that map a frame's device
// timestamp (exposure start, the camera's own clock) onto the host clock
// (CLOCK_MONOTONIC), estimated from the frames themselves, and the check that flags a
// frame whose device timestamp cannot be right.
//
// Model. A frame exposed at device time d arrives at host time h = f(d) + L, where f is
// the clock mapping (an offset and a rate: f(d) = a + (1 + drift) (d - d0)) and L >= 0
// the frame's latency (readout, transfer, the driver): L varies from frame to frame but
// never goes below a floor. A least-squares line through (d, h) would be biased by the
// latency's spread; the lower envelope of the points is not. So the estimator keeps,
// for each bin of `bin_s` seconds of device time, the frame with the smallest h - d,
// fits the rate through those minima by least squares (a line through the fastest
// frames of each bin, whose latency is the floor plus little spread), and sets the
// offset so that the line passes through the lowest point of all: f(d) is the earliest
// the frame could have arrived, i.e. the exposure on the host clock plus the camera's
// minimal latency, which timestamps alone cannot observe. Cameras of one kind share
// that floor, so sets aligned on f agree to the floor's differences.
//
// The rate is fitted only once the bins span `min_drift_span_s` (a crystal's 20-50 ppm
// moves the mapping by < 0.5 ms over 10 s, well inside a set's tolerance; over a
// shorter span the minima's scatter on a busy host — a millisecond — would give a rate
// error of hundreds of ppm); before that drift is 0. The fit goes through the lower
// half of the bins' minima (a bin during which the host was busy throughout sits above
// the envelope). A camera on PTP (IEEE 1588)
// timestamps on the network's shared clock: no drift is fitted for it, only the offset.
//
// Plausibility (check()): a device timestamp that does not increase, that maps to after
// the frame's arrival (beyond `max_early_ns`), or to more than `max_latency_ns` before
// it is implausible; such a frame is flagged and kept out of the estimate. A run of
// `reset_after_implausible` implausible frames in a row means the camera's clock
// itself jumped (a camera that rebooted, a new device under the same id): the estimate
// starts again from the last of them, which is then not flagged.
//
// Memory is fixed at construction; add() and check() never allocate, so a camera's
// receive thread can call them.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace mocap::acquisition {

struct ClockSyncOptions {
  double bin_s = 0.5;                // device time per envelope bin
  int bins = 64;                     // bins kept (32 s at 0.5 s)
  double min_drift_span_s = 10.0;    // fit the rate once the bins span this much
  double max_drift_ppm = 300.0;      // a fitted rate beyond this is refused (crystals: +-50 ppm)
  std::int64_t max_latency_ns = 1'000'000'000;  // exposure before arrival by more: implausible
  // Exposure after arrival by more: implausible. Less is normal while the estimate
  // settles (a frame faster than any before lowers the envelope), so this is loose.
  std::int64_t max_early_ns = 50'000'000;
  // Once the estimate spans `settle_s`, a frame that would lower the envelope by more
  // than this is implausible (a forward glitch of a few ms would otherwise shift the
  // mapping for as long as its bin stays in the window).
  double settle_s = 2.0;
  std::int64_t max_step_down_ns = 2'000'000;
  int reset_after_implausible = 8;
  bool ptp = false;                  // device clock is the PTP network clock: offset only
  bool IsValid(std::string* error) const;
};

struct ClockEstimate {
  bool valid = false;          // at least one plausible frame seen since the last reset
  bool drift_fitted = false;   // the rate has been fitted (span >= min_drift_span_s)
  double drift_ppm = 0.0;      // device clock rate relative to the host's, minus 1, in ppm
  std::int64_t offset_ns = 0;  // host - device at the last frame's device time (f(d) - d)
  double latency_mean_ns = 0;  // mean arrival after f(d) over plausible frames (approximate: a refit
                               // shifts earlier residuals by the change of offset only)
  std::uint64_t frames = 0;    // plausible frames used since the last reset
  std::uint64_t implausible = 0;  // frames flagged (all time)
  std::uint64_t resets = 0;       // times the estimate started again
};

enum class TimestampVerdict : std::uint8_t {
  Plausible,
  NotIncreasing,   // device time did not move forward
  AfterArrival,    // maps to after the frame arrived (or well before the envelope)
  TooOld,          // maps to more than max_latency_ns before arrival
};
std::string_view toString(TimestampVerdict v);

class ClockSync {
 public:
  explicit ClockSync(ClockSyncOptions options = {});  // throws std::invalid_argument

  // One frame: checks it, and adds it to the estimate when plausible. Returns the
  // verdict; the first frame after a reset is always plausible (nothing to compare).
  TimestampVerdict add(std::int64_t device_ns, std::int64_t host_arrival_ns);
  // The host time of device time d (f(d)); identity plus the coarse offset until fitted.
  std::int64_t toHost(std::int64_t device_ns) const;
  const ClockEstimate& estimate() const { return estimate_; }
  // Forget everything (a camera that reconnected may have a new clock).
  void reset();

 private:
  struct Bin {
    std::int64_t index = -1;   // bin number of device time (relative to d0), -1 unused
    double x = 0, y = 0;       // device time, host - device (ns, relative to d0/h0) of its minimum
  };
  TimestampVerdict check(std::int64_t device_ns, std::int64_t host_arrival_ns) const;
  void refit();

  ClockSyncOptions options_;
  ClockEstimate estimate_;
  std::vector<Bin> bins_;  // ring, by bin index
  std::vector<double> residuals_;  // scratch of refit(), reserved
  std::int64_t d0_ = 0, h0_ = 0;  // reference point: the first frame after a reset
  std::int64_t last_device_ns_ = 0;
  double slope_minus_one_ = 0.0;  // fitted drift (dimensionless)
  double intercept_ = 0.0;        // f(d) - d at d0 (ns, relative to h0 - d0)
  double latency_sum_ = 0.0;
  int implausible_run_ = 0;
};

}  // namespace mocap::acquisition
