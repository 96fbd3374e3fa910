#include "acquisition/clock_sync.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace mocap::acquisition {

bool ClockSyncOptions::IsValid(std::string* error) const {
  auto fail = [&](const std::string& field, const std::string& expected) {
    *error = "clock sync: field '" + field + "': expected " + expected;
    return false;
  };
  if (!(bin_s > 0 && bin_s <= 60)) return fail("bin_s", "(0, 60] seconds");
  if (bins < 2 || bins > 4096) return fail("bins", "2..4096");
  if (!(min_drift_span_s > 0)) return fail("min_drift_span_s", "> 0");
  if (!(max_drift_ppm > 0)) return fail("max_drift_ppm", "> 0");
  if (max_latency_ns <= 0) return fail("max_latency_ns", "> 0");
  if (max_early_ns < 0) return fail("max_early_ns", ">= 0");
  if (!(settle_s >= 0)) return fail("settle_s", ">= 0");
  if (max_step_down_ns < 0) return fail("max_step_down_ns", ">= 0");
  if (reset_after_implausible < 1) return fail("reset_after_implausible", ">= 1");
  return true;
}

std::string_view toString(TimestampVerdict v) {
  switch (v) {
    case TimestampVerdict::Plausible: return "plausible";
    case TimestampVerdict::NotIncreasing: return "device timestamp not increasing";
    case TimestampVerdict::AfterArrival: return "exposure after the frame arrived";
    case TimestampVerdict::TooOld: return "exposure too long before the frame arrived";
  }
  return "?";
}

ClockSync::ClockSync(ClockSyncOptions options) : options_(options) {
  std::string error;
  if (!options_.IsValid(&error)) throw std::invalid_argument(error);
  bins_.resize(static_cast<std::size_t>(options_.bins));
  residuals_.reserve(bins_.size());
}

void ClockSync::reset() {
  const std::uint64_t implausible = estimate_.implausible;
  const std::uint64_t resets = estimate_.resets + (estimate_.valid ? 1 : 0);
  estimate_ = {};
  estimate_.implausible = implausible;
  estimate_.resets = resets;
  for (Bin& b : bins_) b = {};
  slope_minus_one_ = 0;
  intercept_ = 0;
  latency_sum_ = 0;
  implausible_run_ = 0;
}

std::int64_t ClockSync::toHost(std::int64_t device_ns) const {
  if (!estimate_.valid) return device_ns;
  const double x = static_cast<double>(device_ns - d0_);
  const double y = intercept_ + slope_minus_one_ * x;  // host - device, relative
  return h0_ + (device_ns - d0_) + static_cast<std::int64_t>(std::llround(y));
}

TimestampVerdict ClockSync::check(std::int64_t device_ns, std::int64_t host_arrival_ns) const {
  if (!estimate_.valid) return TimestampVerdict::Plausible;
  if (device_ns <= last_device_ns_) return TimestampVerdict::NotIncreasing;
  const std::int64_t exposure = toHost(device_ns);
  if (exposure - host_arrival_ns > options_.max_early_ns) return TimestampVerdict::AfterArrival;
  if (static_cast<double>(device_ns - d0_) >= options_.settle_s * 1e9 &&
      exposure - host_arrival_ns > options_.max_step_down_ns)
    return TimestampVerdict::AfterArrival;
  if (host_arrival_ns - exposure > options_.max_latency_ns) return TimestampVerdict::TooOld;
  return TimestampVerdict::Plausible;
}

TimestampVerdict ClockSync::add(std::int64_t device_ns, std::int64_t host_arrival_ns) {
  const TimestampVerdict verdict = check(device_ns, host_arrival_ns);
  if (verdict != TimestampVerdict::Plausible) {
    if (++implausible_run_ < options_.reset_after_implausible) {
      ++estimate_.implausible;
      return verdict;
    }
    // Every recent frame disagrees with the estimate: the clock itself moved. Start
    // again from this frame, the first of the new clock (so it is not flagged).
    reset();
  }
  implausible_run_ = 0;
  if (!estimate_.valid) {
    estimate_.valid = true;
    d0_ = device_ns;
    h0_ = host_arrival_ns;
  }
  last_device_ns_ = device_ns;
  const double x = static_cast<double>(device_ns - d0_);
  const double y = static_cast<double>((host_arrival_ns - h0_) - (device_ns - d0_));
  const auto bin_index = static_cast<std::int64_t>(std::floor(x / (options_.bin_s * 1e9)));
  Bin& bin = bins_[static_cast<std::size_t>(bin_index % options_.bins)];
  const bool new_bin = bin.index != bin_index;
  if (new_bin || y < bin.y) bin = Bin{bin_index, x, y};
  if (new_bin) refit();
  double r = y - (intercept_ + slope_minus_one_ * x);
  if (r < 0) {
    // Faster than any frame before: the envelope comes down to it.
    intercept_ += r;
    latency_sum_ -= r * static_cast<double>(estimate_.frames);  // earlier residuals grow by -r
    r = 0;
  }
  latency_sum_ += r;
  ++estimate_.frames;
  estimate_.latency_mean_ns = std::max(0.0, latency_sum_ / static_cast<double>(estimate_.frames));
  estimate_.drift_ppm = slope_minus_one_ * 1e6;
  estimate_.offset_ns = toHost(device_ns) - device_ns;
  return TimestampVerdict::Plausible;
}

void ClockSync::refit() {
  double min_x = std::numeric_limits<double>::infinity(), max_x = -min_x;
  double sx = 0, sy = 0, n = 0;
  for (const Bin& b : bins_) {
    if (b.index < 0) continue;
    min_x = std::min(min_x, b.x);
    max_x = std::max(max_x, b.x);
    sx += b.x;
    sy += b.y;
    n += 1;
  }
  if (n < 2) return;
  if (!options_.ptp && max_x - min_x >= options_.min_drift_span_s * 1e9) {
    // Least squares through the bins' minima, then again through the lower half of
    // them: a bin whose fastest frame was still slow (the host was busy for all of
    // it) sits above the envelope and would tilt the line.
    auto fit = [&](double max_residual, double slope0, double intercept0, double* slope_out) {
      double n = 0, sx = 0, sy = 0;
      for (const Bin& b : bins_) {
        if (b.index < 0 || b.y - (intercept0 + slope0 * b.x) > max_residual) continue;
        sx += b.x, sy += b.y, n += 1;
      }
      if (n < 2) return false;
      const double mx = sx / n, my = sy / n;
      double sxx = 0, sxy = 0;
      for (const Bin& b : bins_) {
        if (b.index < 0 || b.y - (intercept0 + slope0 * b.x) > max_residual) continue;
        sxx += (b.x - mx) * (b.x - mx);
        sxy += (b.x - mx) * (b.y - my);
      }
      if (!(sxx > 0)) return false;
      *slope_out = sxy / sxx;
      return true;
    };
    double slope = 0;
    if (fit(std::numeric_limits<double>::infinity(), 0, 0, &slope)) {
      double c = std::numeric_limits<double>::infinity();
      residuals_.clear();
      for (const Bin& b : bins_)
        if (b.index >= 0) c = std::min(c, b.y - slope * b.x);
      for (const Bin& b : bins_)
        if (b.index >= 0) residuals_.push_back(b.y - (c + slope * b.x));
      std::nth_element(residuals_.begin(), residuals_.begin() + static_cast<std::ptrdiff_t>(residuals_.size() / 2),
                       residuals_.end());
      const double median = residuals_[residuals_.size() / 2];
      double refined = slope;
      if (fit(median, slope, c, &refined)) slope = refined;
      if (std::abs(slope) * 1e6 <= options_.max_drift_ppm) {
        slope_minus_one_ = slope;
        estimate_.drift_fitted = true;
      }
    }
  }
  // The line passes through the lowest of the bins' minima.
  double intercept = std::numeric_limits<double>::infinity();
  for (const Bin& b : bins_)
    if (b.index >= 0) intercept = std::min(intercept, b.y - slope_minus_one_ * b.x);
  // Residuals measured against the old line change by the difference.
  latency_sum_ += (intercept_ - intercept) * static_cast<double>(estimate_.frames);
  intercept_ = intercept;
}

}  // namespace mocap::acquisition
