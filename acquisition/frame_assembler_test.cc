#include "acquisition/frame_assembler.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

namespace mocap::acquisition {
namespace {

struct Emitted {
  std::uint64_t key;
  std::int64_t time_ns;
  std::uint64_t mask;
  std::vector<std::uint64_t> handles;
};

struct Fixture {
  std::vector<Emitted> sets;
  FrameAssembler assembler;
  Fixture(int cameras, AssemblerOptions options)
      : assembler(cameras, options, [this](const AssembledSet& s) {
          Emitted e{s.key, s.time_ns, s.camera_mask, {}};
          for (std::size_t c = 0; c < s.handles.size(); ++c)
            e.handles.push_back((s.camera_mask >> c) & 1 ? s.handles[c] : 0);
          sets.push_back(e);
        }) {}
  bool add(int camera, std::uint64_t sequence, std::int64_t now_ns = 0, std::uint64_t connected = ~0ull) {
    return result(camera, sequence, now_ns, connected) == AddResult::Accepted;
  }
  AddResult result(int camera, std::uint64_t sequence, std::int64_t now_ns = 0, std::uint64_t connected = ~0ull) {
    return assembler.add(AssemblerFrame{camera, sequence, static_cast<std::int64_t>(sequence) * 8'333'333, now_ns,
                                        sequence * 10 + static_cast<std::uint64_t>(camera)},
                         connected, now_ns);
  }
};

TEST(FrameAssembler, GroupsInterleavedArrivalsByTriggerIntoCompleteSetsInOrder) {
  Fixture f(3, {});
  // Arrival order varies by trigger; each camera's own order is kept.
  for (std::uint64_t k = 0; k < 10; ++k) {
    const int order[3][3] = {{0, 1, 2}, {2, 0, 1}, {1, 2, 0}};
    for (int i = 0; i < 3; ++i) ASSERT_TRUE(f.add(order[k % 3][i], k));
  }
  ASSERT_EQ(f.sets.size(), 10u);
  for (std::uint64_t k = 0; k < 10; ++k) {
    EXPECT_EQ(f.sets[k].key, k);
    EXPECT_EQ(f.sets[k].mask, 0b111u);
    for (int c = 0; c < 3; ++c) EXPECT_EQ(f.sets[k].handles[static_cast<std::size_t>(c)], k * 10 + static_cast<std::uint64_t>(c));
  }
  EXPECT_EQ(f.assembler.openSets(), 0);
}

TEST(FrameAssembler, ClosesASetWithoutTheCameraThatMovedPastIt) {
  Fixture f(3, {});
  f.add(0, 0), f.add(1, 0), f.add(2, 0);
  f.add(0, 1), f.add(1, 1);  // camera 2 lost trigger 1
  EXPECT_EQ(f.sets.size(), 1u);  // set 1 still waits: camera 2 may deliver it
  f.add(2, 2);                   // it delivered trigger 2: it will not deliver 1
  ASSERT_EQ(f.sets.size(), 2u);
  EXPECT_EQ(f.sets[1].key, 1u);
  EXPECT_EQ(f.sets[1].mask, 0b011u);
  f.add(0, 2), f.add(1, 2);
  ASSERT_EQ(f.sets.size(), 3u);
  EXPECT_EQ(f.sets[2].mask, 0b111u);
}

TEST(FrameAssembler, DoesNotWaitForADisconnectedCamera) {
  Fixture f(3, {});
  const std::uint64_t without_camera_1 = 0b101;
  f.add(0, 0, 0, without_camera_1);
  f.add(2, 0, 0, without_camera_1);
  ASSERT_EQ(f.sets.size(), 1u);
  EXPECT_EQ(f.sets[0].mask, without_camera_1);
}

TEST(FrameAssembler, ClosesASetAfterTheTimeoutWhenACameraFallsSilent) {
  AssemblerOptions o;
  o.timeout_ns = 50'000'000;
  Fixture f(2, o);
  f.add(0, 0, 1'000'000'000);
  f.assembler.poll(~0ull, 1'040'000'000);
  EXPECT_TRUE(f.sets.empty());
  f.assembler.poll(~0ull, 1'050'000'000);
  ASSERT_EQ(f.sets.size(), 1u);
  EXPECT_EQ(f.sets[0].mask, 0b01u);
}

TEST(FrameAssembler, ForcesTheOldestSetOutWhenMaxOpenAreOpen) {
  AssemblerOptions o;
  o.max_open = 3;
  Fixture f(2, o);
  for (std::uint64_t k = 0; k < 3; ++k) f.add(0, k);  // camera 1 silent (not yet past)
  EXPECT_EQ(f.assembler.openSets(), 3);
  EXPECT_TRUE(f.sets.empty());
  f.add(0, 3);
  ASSERT_EQ(f.sets.size(), 1u);
  EXPECT_EQ(f.sets[0].key, 0u);
  EXPECT_EQ(f.assembler.openSets(), 3);
}

TEST(FrameAssembler, RefusesLateAndDuplicateFrames) {
  Fixture f(2, {});
  f.add(0, 0), f.add(1, 0);
  f.add(0, 1);
  EXPECT_EQ(f.result(1, 0), AddResult::Late);       // its set was emitted
  EXPECT_EQ(f.result(0, 1), AddResult::Duplicate);  // a second frame of trigger 1 from camera 0
  EXPECT_TRUE(f.add(1, 1));
  EXPECT_EQ(f.sets.size(), 2u);
}

TEST(FrameAssembler, GroupsFreeRunningCamerasByNearestTimestampWithinTolerance) {
  AssemblerOptions o;
  o.grouping = Grouping::Timestamp;
  o.frame_rate_hz = 100;  // 10 ms period, tolerance 5 ms
  std::vector<Emitted> sets;
  std::vector<std::int64_t> time_of_handle;
  FrameAssembler a(3, o, [&](const AssembledSet& s) {
    Emitted e{s.key, s.time_ns, s.camera_mask, {}};
    for (std::size_t c = 0; c < 3; ++c) e.handles.push_back(s.handles[c]);
    sets.push_back(e);
  });
  // Phases 0, 3.7 ms, 8.1 ms (camera 2's nearest frame to camera 0's k-th is its (k-1)-th).
  const std::int64_t phase[3] = {0, 3'700'000, 8'100'000};
  const std::int64_t latency = 2'000'000;
  // Frames in arrival order.
  struct F {
    int c;
    std::int64_t t;
  };
  std::vector<F> frames;
  for (int k = 0; k < 50; ++k)
    for (int c = 0; c < 3; ++c) frames.push_back({c, 10'000'000LL * k + phase[c]});
  std::sort(frames.begin(), frames.end(), [](const F& x, const F& y) { return x.t < y.t; });
  for (const F& fr : frames) {
    time_of_handle.push_back(fr.t);
    EXPECT_EQ(a.add(AssemblerFrame{fr.c, 0, fr.t, fr.t + latency, time_of_handle.size() - 1}, ~0ull, fr.t + latency),
              AddResult::Accepted);
  }
  a.flush();
  ASSERT_GE(sets.size(), 49u);
  int complete = 0;
  for (std::size_t i = 0; i < sets.size(); ++i) {
    if (i > 0) {
      EXPECT_GT(sets[i].time_ns, sets[i - 1].time_ns);
    }
    for (int c = 0; c < 3; ++c) {
      if (!((sets[i].mask >> c) & 1)) continue;
      EXPECT_LE(std::llabs(time_of_handle[sets[i].handles[static_cast<std::size_t>(c)]] - sets[i].time_ns), 5'000'000);
    }
    complete += sets[i].mask == 0b111;
  }
  EXPECT_GE(complete, 48);  // all but the ends
  // Keys are the slots, set times their centres.
  for (const Emitted& s : sets) EXPECT_EQ(s.time_ns, 10'000'000LL * static_cast<std::int64_t>(s.key));
}

TEST(FrameAssembler, RefusesAFrameOutsideTheToleranceOfItsSlot) {
  AssemblerOptions o;
  o.grouping = Grouping::Timestamp;
  o.frame_rate_hz = 100;
  o.tolerance_ns = 1'000'000;
  FrameAssembler a(2, o, [](const AssembledSet&) {});
  EXPECT_EQ(a.add(AssemblerFrame{0, 0, 0, 0, 1}, ~0ull, 0), AddResult::Accepted);
  EXPECT_EQ(a.add(AssemblerFrame{1, 0, 1'500'000, 0, 2}, ~0ull, 0), AddResult::Unaligned);
  EXPECT_EQ(a.add(AssemblerFrame{1, 0, 10'900'000, 0, 3}, ~0ull, 0), AddResult::Accepted);
}

}  // namespace
}  // namespace mocap::acquisition
