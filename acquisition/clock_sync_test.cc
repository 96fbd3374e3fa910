#include "acquisition/clock_sync.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <random>

namespace mocap::acquisition {
namespace {

// A camera clock against the host's: device = offset + t (1 + drift); a frame exposed
// at t arrives at host t + floor + exponential spread.
struct SimClock {
  double drift = 30e-6;
  std::int64_t device_offset_ns = 987'654'321'000;
  std::int64_t host_offset_ns = 5'000'000'000;
  double latency_floor_s = 1e-3, latency_mean_extra_s = 0.5e-3;
  std::mt19937_64 rng{7};
  std::int64_t device(double t) const {
    return device_offset_ns + static_cast<std::int64_t>(std::llround(t * 1e9 * (1 + drift)));
  }
  std::int64_t exposureOnHost(double t) const { return host_offset_ns + static_cast<std::int64_t>(std::llround(t * 1e9)); }
  std::int64_t arrival(double t) {
    std::exponential_distribution<double> extra(1.0 / latency_mean_extra_s);
    return exposureOnHost(t + latency_floor_s + extra(rng));
  }
};

TEST(ClockSync, RecoversDriftToAFewPpmAndMapsExposureToTheLatencyFloor) {
  SimClock sim;
  ClockSync sync;
  const double rate = 120;
  for (int k = 0; k < 30 * 120; ++k) {
    const double t = k / rate;
    ASSERT_EQ(sync.add(sim.device(t), sim.arrival(t)), TimestampVerdict::Plausible) << k;
  }
  const ClockEstimate& e = sync.estimate();
  EXPECT_TRUE(e.valid);
  EXPECT_TRUE(e.drift_fitted);
  // The host clock runs 1 / (1 + drift) device seconds per second: drift(host per device) = -30 ppm.
  EXPECT_NEAR(e.drift_ppm, -30.0, 3.0);
  // The mapping lands on exposure + the latency floor, to within the floor's spread.
  const double t = 29.5;
  const double error_us = (sync.toHost(sim.device(t)) - sim.exposureOnHost(t + sim.latency_floor_s)) / 1e3;
  EXPECT_NEAR(error_us, 0.0, 60.0);
  EXPECT_NEAR(e.latency_mean_ns / 1e6, 0.5, 0.15);  // the spread above the floor
  EXPECT_EQ(e.implausible, 0u);
}

TEST(ClockSync, LeavesDriftAtZeroUntilTheBinsSpanTheMinimum) {
  SimClock sim;
  ClockSync sync;  // min_drift_span_s = 10
  for (int k = 0; k < 8 * 120; ++k) sync.add(sim.device(k / 120.0), sim.arrival(k / 120.0));
  EXPECT_FALSE(sync.estimate().drift_fitted);
  EXPECT_EQ(sync.estimate().drift_ppm, 0.0);
  // Still good to the drift over the span (30 ppm x 8 s = 240 us) plus the spread.
  const double t = 7.9;
  EXPECT_NEAR((sync.toHost(sim.device(t)) - sim.exposureOnHost(t + sim.latency_floor_s)) / 1e3, 0.0, 300.0);
}

TEST(ClockSync, ABusyHostDoesNotTiltTheRate) {
  // One bin in four the host is busy throughout: every frame of it 3-8 ms late.
  SimClock sim;
  ClockSync sync;
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> busy(3e-3, 8e-3);
  for (int k = 0; k < 30 * 120; ++k) {
    const double t = k / 120.0;
    const bool busy_bin = static_cast<int>(t / 0.5) % 4 == 1;
    std::int64_t arrival = sim.arrival(t);
    if (busy_bin) arrival += static_cast<std::int64_t>(busy(rng) * 1e9);
    sync.add(sim.device(t), arrival);
  }
  ASSERT_TRUE(sync.estimate().drift_fitted);
  EXPECT_NEAR(sync.estimate().drift_ppm, -30.0, 5.0);
}

TEST(ClockSync, FlagsJumpsAndBackwardsTimestampsWithoutDisturbingTheEstimate) {
  SimClock sim;
  ClockSync sync;
  int flagged = 0;
  for (int k = 0; k < 10 * 120; ++k) {
    const double t = k / 120.0;
    std::int64_t d = sim.device(t);
    TimestampVerdict expected = TimestampVerdict::Plausible;
    if (k > 100 && k % 97 == 0) {
      d += 2'000'000'000;  // 2 s in the future
      expected = TimestampVerdict::AfterArrival;
    } else if (k > 100 && k % 89 == 0) {
      d -= 1'500'000'000;  // 1.5 s in the past: also backwards
      expected = TimestampVerdict::NotIncreasing;
    }
    const TimestampVerdict v = sync.add(d, sim.arrival(t));
    EXPECT_EQ(v, expected) << "frame " << k;
    flagged += v != TimestampVerdict::Plausible;
  }
  EXPECT_EQ(sync.estimate().implausible, static_cast<std::uint64_t>(flagged));
  EXPECT_GT(flagged, 15);
  const double t = 9.9;
  EXPECT_NEAR((sync.toHost(sim.device(t)) - sim.exposureOnHost(t + sim.latency_floor_s)) / 1e3, 0.0, 100.0);
}

TEST(ClockSync, FlagsASmallForwardGlitchOnceTheEstimateHasSettled) {
  SimClock sim;
  ClockSync sync;
  for (int k = 0; k < 3 * 120; ++k) sync.add(sim.device(k / 120.0), sim.arrival(k / 120.0));
  // 20 ms ahead: within max_early_ns, but it would pull the envelope down 20 ms.
  const double t = 3.0;
  EXPECT_EQ(sync.add(sim.device(t) + 20'000'000, sim.arrival(t)), TimestampVerdict::AfterArrival);
  const double t2 = 3.1;
  EXPECT_NEAR((sync.toHost(sim.device(t2)) - sim.exposureOnHost(t2 + sim.latency_floor_s)) / 1e3, 0.0, 100.0);
}

TEST(ClockSync, FlagsATimestampFarOlderThanItsArrival) {
  SimClock sim;
  ClockSync sync;
  for (int k = 0; k < 120; ++k) sync.add(sim.device(k / 120.0), sim.arrival(k / 120.0));
  // A frame whose device time says it was exposed 3 s before it arrived (yet later
  // than the previous frame: a stalled delivery).
  const double t = 1.0;
  EXPECT_EQ(sync.add(sim.device(t), sim.arrival(t + 3.0)), TimestampVerdict::TooOld);
}

TEST(ClockSync, StartsAgainWhenTheCameraClockItselfJumps) {
  SimClock sim;
  ClockSync sync;
  for (int k = 0; k < 240; ++k) sync.add(sim.device(k / 120.0), sim.arrival(k / 120.0));
  // The camera reboots: its clock restarts near zero.
  SimClock rebooted = sim;
  rebooted.device_offset_ns = 1000;
  int flagged = 0;
  for (int k = 240; k < 480; ++k) {
    const double t = k / 120.0;
    flagged += sync.add(rebooted.device(t), sim.arrival(t)) != TimestampVerdict::Plausible;
  }
  ClockSyncOptions defaults;
  EXPECT_EQ(flagged, defaults.reset_after_implausible - 1);
  EXPECT_EQ(sync.estimate().resets, 1u);
  const double t = 3.9;
  EXPECT_NEAR((sync.toHost(rebooted.device(t)) - sim.exposureOnHost(t + sim.latency_floor_s)) / 1e3, 0.0, 300.0);
}

TEST(ClockSync, FitsNoDriftForACameraOnPtp) {
  SimClock sim;
  ClockSyncOptions options;
  options.ptp = true;
  ClockSync sync(options);
  for (int k = 0; k < 10 * 120; ++k) sync.add(sim.device(k / 120.0), sim.arrival(k / 120.0));
  EXPECT_FALSE(sync.estimate().drift_fitted);
  EXPECT_EQ(sync.estimate().drift_ppm, 0.0);
}

TEST(ClockSync, RefusesInvalidOptionsNamingTheField) {
  ClockSyncOptions options;
  options.bins = 1;
  try {
    ClockSync sync(options);
    FAIL() << "accepted bins = 1";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("'bins'"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace mocap::acquisition
