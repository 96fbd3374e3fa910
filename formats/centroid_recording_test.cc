#include "formats/centroid_recording.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <bit>
#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>
#include <string>
#include <vector>

namespace mocap::formats {
namespace {

namespace fs = std::filesystem;
using Bytes = std::vector<char>;

class CentroidRecordingTest : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    root_ = fs::temp_directory_path() / (std::string("mocap_take_test_") + info->name() + "_" + std::to_string(::getpid()));
    fs::remove_all(root_);
    fs::create_directories(root_);
  }
  void TearDown() override { fs::remove_all(root_); }
  std::string dir(const std::string& name) const { return (root_ / name).string(); }
  fs::path root_;
};

TakeInfo sampleInfo(int cameras) {
  TakeInfo info;
  info.kind = "wand";
  info.frame_rate_hz = 120.0;
  for (int c = 0; c < cameras; ++c)
    info.cameras.push_back({"cam" + std::to_string(c), "sim:cam" + std::to_string(c), 1280, 1024});
  return info;
}

CentroidRecord record(int camera, std::uint64_t trigger, std::uint8_t status = 0, int centroids = 2) {
  CentroidRecord r;
  r.camera = camera;
  r.status = status;
  r.frame_id = 1000 + trigger;
  r.trigger_sequence = trigger;
  // Unsigned arithmetic: a large trigger wraps instead of overflowing.
  r.device_timestamp_ns = static_cast<std::int64_t>(trigger * 8'333'333u);
  r.host_timestamp_ns = static_cast<std::int64_t>(trigger * 8'333'333u + 250'000u);
  for (int i = 0; i < centroids; ++i)
    r.centroids.push_back({10.5 + i + camera * 100.0, 20.25 + static_cast<double>(trigger), 12.0f + i, 900.5f});
  return r;
}

void writeTake(const std::string& take_dir, const TakeInfo& info, const std::vector<CentroidRecord>& records) {
  CentroidRecordingWriter writer(take_dir, info);
  for (const CentroidRecord& r : records) writer.write(r);
  EXPECT_EQ(writer.records(), records.size());
  writer.close();
}

Bytes readBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return Bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}
void writeBytes(const std::string& path, const Bytes& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

std::size_t recordBytes(const CentroidRecord& r) { return 44 + 24 * r.centroids.size(); }

void expectSameRecord(const CentroidRecord& a, const CentroidRecord& b) {
  EXPECT_EQ(a.camera, b.camera);
  EXPECT_EQ(a.status, b.status);
  EXPECT_EQ(a.frame_id, b.frame_id);
  EXPECT_EQ(a.trigger_sequence, b.trigger_sequence);
  EXPECT_EQ(a.device_timestamp_ns, b.device_timestamp_ns);
  EXPECT_EQ(a.host_timestamp_ns, b.host_timestamp_ns);
  ASSERT_EQ(a.centroids.size(), b.centroids.size());
  for (std::size_t i = 0; i < a.centroids.size(); ++i) {
    // Bit patterns, so that a NaN area or a -0.0 round-trips as itself.
    EXPECT_EQ(std::bit_cast<std::uint64_t>(a.centroids[i].x_px), std::bit_cast<std::uint64_t>(b.centroids[i].x_px));
    EXPECT_EQ(std::bit_cast<std::uint64_t>(a.centroids[i].y_px), std::bit_cast<std::uint64_t>(b.centroids[i].y_px));
    EXPECT_EQ(std::bit_cast<std::uint32_t>(a.centroids[i].area_px), std::bit_cast<std::uint32_t>(b.centroids[i].area_px));
    EXPECT_EQ(std::bit_cast<std::uint32_t>(a.centroids[i].intensity),
              std::bit_cast<std::uint32_t>(b.centroids[i].intensity));
  }
}

// The message names the file, the byte offset and the field.
void expectTakeError(const std::string& take_dir, const std::string& file, std::uint64_t offset,
                     const std::string& field) {
  try {
    readCentroidTake(take_dir);
    ADD_FAILURE() << "read a corrupt take (expected an error at byte " << offset << ", field " << field << ")";
  } catch (const TakeError& e) {
    const std::string expected = file + ": byte " + std::to_string(offset) + ": field '" + field + "'";
    EXPECT_NE(std::string(e.what()).find(expected), std::string::npos) << e.what() << "\nexpected: " << expected;
  }
}

TEST_F(CentroidRecordingTest, RoundTripOfManyRecordsIsExact) {
  std::mt19937_64 rng(42);
  std::uniform_real_distribution<double> px(-5.0, 1300.0);
  std::uniform_real_distribution<float> area(0.0f, 400.0f);
  std::uniform_int_distribution<int> count(0, 30);
  const TakeInfo info = sampleInfo(5);
  std::vector<CentroidRecord> records;
  for (std::uint64_t t = 0; t < 600; ++t) {
    for (int c = 0; c < 5; ++c) {
      CentroidRecord r;
      r.camera = c;
      r.status = static_cast<std::uint8_t>(rng() % 7 == 0 ? rng() % 6 : 0);
      r.frame_id = rng();
      r.trigger_sequence = t;
      r.device_timestamp_ns = static_cast<std::int64_t>(rng());  // negative ones too
      r.host_timestamp_ns = static_cast<std::int64_t>(rng());
      const int n = count(rng);
      for (int i = 0; i < n; ++i) r.centroids.push_back({px(rng), px(rng), area(rng), area(rng) * 37.0f});
      records.push_back(std::move(r));
    }
  }
  // The extremes of every field.
  CentroidRecord extreme;
  extreme.camera = 4;
  extreme.status = 255;
  extreme.frame_id = std::numeric_limits<std::uint64_t>::max();
  extreme.trigger_sequence = std::numeric_limits<std::uint64_t>::max();
  extreme.device_timestamp_ns = std::numeric_limits<std::int64_t>::min();
  extreme.host_timestamp_ns = std::numeric_limits<std::int64_t>::max();
  extreme.centroids.push_back({-0.0, std::numeric_limits<double>::denorm_min(), std::numeric_limits<float>::quiet_NaN(),
                               -std::numeric_limits<float>::infinity()});
  extreme.centroids.push_back({std::numeric_limits<double>::max(), -1e-300, -0.0f, std::numeric_limits<float>::max()});
  records.push_back(extreme);

  const std::string take_dir = dir("take");
  writeTake(take_dir, info, records);
  std::size_t expected_size = 16;
  for (const auto& r : records) expected_size += recordBytes(r);
  EXPECT_EQ(fs::file_size(take_dir + "/centroids.bin"), expected_size);

  const CentroidTake take = readCentroidTake(take_dir);
  EXPECT_FALSE(take.truncated_tail);
  EXPECT_EQ(take.info.kind, "wand");
  EXPECT_EQ(take.info.frame_rate_hz, 120.0);
  EXPECT_FALSE(take.info.created_utc.empty());
  ASSERT_EQ(take.info.cameras.size(), 5u);
  EXPECT_EQ(take.info.cameras[3].name, "cam3");
  EXPECT_EQ(take.info.cameras[3].backend_id, "sim:cam3");
  EXPECT_EQ(take.info.cameras[3].width, 1280);
  EXPECT_EQ(take.info.cameras[3].height, 1024);
  ASSERT_EQ(take.records.size(), records.size());
  for (std::size_t i = 0; i < records.size(); ++i) {
    SCOPED_TRACE("record " + std::to_string(i));
    expectSameRecord(records[i], take.records[i]);
  }
}

TEST_F(CentroidRecordingTest, BytesAreAsSpecified) {
  // Decoded by hand from the header's layout, not through the reader.
  const std::string take_dir = dir("take");
  CentroidRecord r = record(2, 0x0102030405060708ULL, 3, 1);
  r.frame_id = 0x1112131415161718ULL;
  r.device_timestamp_ns = -2;
  r.host_timestamp_ns = 0x2122232425262728LL;
  r.centroids = {{1.5, -2.0, 3.25f, 0.5f}};
  writeTake(take_dir, sampleInfo(3), {r});
  const Bytes b = readBytes(take_dir + "/centroids.bin");
  ASSERT_EQ(b.size(), 16u + 44u + 24u);
  auto u8 = [&](std::size_t i) { return static_cast<unsigned>(static_cast<unsigned char>(b[i])); };
  EXPECT_EQ(std::string(b.data(), 8), "MOCAPCEN");
  EXPECT_EQ(u8(8), 1u);  // version 1, little-endian
  EXPECT_EQ(u8(9) | u8(10) | u8(11), 0u);
  EXPECT_EQ(u8(12), 3u);  // camera count
  EXPECT_EQ(std::string(b.data() + 16, 4), "TNEC");
  EXPECT_EQ(u8(20), 2u);  // camera index, u16
  EXPECT_EQ(u8(21), 0u);
  EXPECT_EQ(u8(22), 3u);  // status
  EXPECT_EQ(u8(23), 0u);  // reserved
  for (int i = 0; i < 8; ++i) {
    EXPECT_EQ(u8(24 + i), 0x18u - i) << "frame_id byte " << i;
    EXPECT_EQ(u8(32 + i), 0x08u - i) << "trigger byte " << i;
    EXPECT_EQ(u8(40 + i), i == 0 ? 0xFEu : 0xFFu) << "device timestamp byte " << i;
    EXPECT_EQ(u8(48 + i), 0x28u - i) << "host timestamp byte " << i;
  }
  EXPECT_EQ(u8(56), 1u);  // centroid count
  EXPECT_EQ(u8(57) | u8(58) | u8(59), 0u);
  // 1.5 = 0x3FF8000000000000, -2.0 = 0xC000000000000000, 3.25f = 0x40500000, 0.5f = 0x3F000000
  const unsigned centroid[24] = {0, 0, 0, 0, 0, 0, 0xF8, 0x3F, 0, 0, 0, 0, 0, 0, 0, 0xC0, 0, 0, 0x50, 0x40, 0, 0, 0, 0x3F};
  for (int i = 0; i < 24; ++i) EXPECT_EQ(u8(60 + i), centroid[i]) << "centroid byte " << i;
}

TEST_F(CentroidRecordingTest, TheWriterFlushesEveryRecord) {
  const std::string take_dir = dir("take");
  CentroidRecordingWriter writer(take_dir, sampleInfo(2));
  EXPECT_EQ(fs::file_size(take_dir + "/centroids.bin"), 16u);
  writer.write(record(0, 1));
  writer.write(record(1, 1, 0, 5));
  // Still open: what a crash now would leave on disk is already complete.
  EXPECT_EQ(fs::file_size(take_dir + "/centroids.bin"), 16u + (44 + 48) + (44 + 120));
  const CentroidTake take = readCentroidTake(take_dir);
  EXPECT_EQ(take.records.size(), 2u);
  EXPECT_FALSE(take.truncated_tail);
  EXPECT_EQ(writer.records(), 2u);
  writer.close();
  EXPECT_THROW(writer.write(record(0, 2)), TakeError);
  writer.close();  // twice is harmless
}

TEST_F(CentroidRecordingTest, TruncationAtEveryByteOfTheLastRecordKeepsTheCompleteOnes) {
  const std::string take_dir = dir("take");
  const std::vector<CentroidRecord> records = {record(0, 1, 0, 1), record(1, 1, 0, 0), record(2, 1, 0, 3)};
  writeTake(take_dir, sampleInfo(3), records);
  const Bytes full = readBytes(take_dir + "/centroids.bin");
  const std::size_t last_start = 16 + recordBytes(records[0]) + recordBytes(records[1]);
  ASSERT_EQ(full.size(), last_start + recordBytes(records[2]));
  const std::string cut_dir = dir("cut");
  fs::create_directories(cut_dir);
  fs::copy_file(take_dir + "/take.json", cut_dir + "/take.json");
  for (std::size_t cut = last_start; cut < full.size(); ++cut) {
    SCOPED_TRACE("cut at byte " + std::to_string(cut));
    writeBytes(cut_dir + "/centroids.bin", Bytes(full.begin(), full.begin() + static_cast<std::ptrdiff_t>(cut)));
    const CentroidTake take = readCentroidTake(cut_dir);
    ASSERT_EQ(take.records.size(), 2u);
    EXPECT_EQ(take.truncated_tail, cut > last_start);  // cut == start: a clean end
    expectSameRecord(records[0], take.records[0]);
    expectSameRecord(records[1], take.records[1]);
  }
  // A header cut short is an error, not an empty take: there is no version to trust.
  for (std::size_t cut : {0, 5, 15}) {
    writeBytes(cut_dir + "/centroids.bin", Bytes(full.begin(), full.begin() + static_cast<std::ptrdiff_t>(cut)));
    expectTakeError(cut_dir, cut_dir + "/centroids.bin", 0, "header");
  }
  // The header alone is an empty take.
  writeBytes(cut_dir + "/centroids.bin", Bytes(full.begin(), full.begin() + 16));
  EXPECT_TRUE(readCentroidTake(cut_dir).records.empty());
}

TEST_F(CentroidRecordingTest, CorruptionsNameFileOffsetAndField) {
  const std::string take_dir = dir("take");
  const std::vector<CentroidRecord> records = {record(0, 1, 0, 2), record(1, 1, 0, 2), record(2, 1, 0, 2),
                                               record(0, 2, 0, 2)};
  writeTake(take_dir, sampleInfo(3), records);
  const std::string bin = take_dir + "/centroids.bin";
  const Bytes good = readBytes(bin);
  const std::size_t r1 = 16 + recordBytes(records[0]);  // start of record 1
  struct Case {
    const char* what;
    std::size_t byte;
    std::vector<unsigned char> value;
    std::uint64_t offset;
    const char* field;
  };
  const std::vector<Case> cases = {
      {"file magic", 0, {'X'}, 0, "magic"},
      {"version", 8, {2}, 8, "version"},
      {"camera count", 12, {4}, 12, "camera_count"},
      {"record magic", r1, {'X'}, r1, "record magic"},
      {"camera index", r1 + 4, {3}, r1 + 4, "camera index"},
      {"camera index high byte", r1 + 5, {1}, r1 + 4, "camera index"},
      {"reserved", r1 + 7, {9}, r1 + 7, "reserved"},
      // A count too large for the file, with whole records after it.
      {"count past the end", r1 + 40, {0xFF, 0xFF, 0, 0}, r1 + 40, "centroid count"},
      // A count too small: the next record starts inside this one's centroids.
      {"count too small", r1 + 40, {1}, r1 + 44 + 24, "record magic"},
      // x of record 1's second centroid: 0x7FF8... is a NaN.
      {"NaN x", r1 + 44 + 24 + 6, {0xF8, 0x7F}, r1 + 44 + 24, "x_px"},
      {"infinite y", r1 + 44 + 8, {0, 0, 0, 0, 0, 0, 0xF0, 0x7F}, r1 + 44 + 8, "y_px"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.what);
    Bytes bad = good;
    for (std::size_t i = 0; i < c.value.size(); ++i) bad[c.byte + i] = static_cast<char>(c.value[i]);
    writeBytes(bin, bad);
    expectTakeError(take_dir, bin, c.offset, c.field);
  }
  // Garbage after the last record is not a truncated record.
  Bytes tail = good;
  tail.push_back('x');
  writeBytes(bin, tail);
  expectTakeError(take_dir, bin, good.size(), "record magic");
  // A non-zero status, an area NaN: recorded as they are, not errors.
  writeBytes(bin, good);
  EXPECT_EQ(readCentroidTake(take_dir).records.size(), 4u);
}

TEST_F(CentroidRecordingTest, RefusesToCreateOverAnExistingTake) {
  const std::string take_dir = dir("take");
  writeTake(take_dir, sampleInfo(2), {record(0, 1), record(1, 1)});
  const Bytes bin = readBytes(take_dir + "/centroids.bin");
  const Bytes json = readBytes(take_dir + "/take.json");
  try {
    CentroidRecordingWriter again(take_dir, sampleInfo(2));
    ADD_FAILURE() << "created a take over an existing one";
  } catch (const TakeError& e) {
    EXPECT_NE(std::string(e.what()).find(take_dir), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("already"), std::string::npos) << e.what();
  }
  EXPECT_EQ(readBytes(take_dir + "/centroids.bin"), bin);
  EXPECT_EQ(readBytes(take_dir + "/take.json"), json);
  // Either file alone is enough to refuse, and the other is not created.
  for (const char* present : {"take.json", "centroids.bin"}) {
    const std::string other = std::string(present) == "take.json" ? "centroids.bin" : "take.json";
    const std::string d = dir(std::string("half_") + present);
    fs::create_directories(d);
    writeBytes(d + "/" + present, Bytes{'x'});
    EXPECT_THROW((CentroidRecordingWriter{d, sampleInfo(2)}), TakeError) << present;
    EXPECT_FALSE(fs::exists(d + "/" + other)) << present;
    EXPECT_EQ(readBytes(d + "/" + present), Bytes{'x'});
  }
}

TEST_F(CentroidRecordingTest, WriterRefusesBadInput) {
  TakeInfo info = sampleInfo(2);
  info.frame_rate_hz = 0;
  EXPECT_THROW((CentroidRecordingWriter{dir("a"), info}), TakeError);
  EXPECT_FALSE(fs::exists(dir("a") + "/take.json"));
  info = sampleInfo(0);
  EXPECT_THROW((CentroidRecordingWriter{dir("b"), info}), TakeError);
  info = sampleInfo(2);
  info.cameras[1].name = "cam0";
  EXPECT_THROW((CentroidRecordingWriter{dir("c"), info}), TakeError);

  const std::string take_dir = dir("take");
  CentroidRecordingWriter writer(take_dir, sampleInfo(2));
  writer.write(record(0, 1));
  const auto size = fs::file_size(take_dir + "/centroids.bin");
  try {
    writer.write(record(2, 1));
    ADD_FAILURE();
  } catch (const TakeError& e) {
    EXPECT_NE(std::string(e.what()).find("camera index"), std::string::npos) << e.what();
  }
  EXPECT_THROW(writer.write(record(-1, 1)), TakeError);
  CentroidRecord nan_record = record(1, 1);
  nan_record.centroids[1].y_px = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(writer.write(nan_record), TakeError);
  // Refused records leave nothing behind and the writer goes on.
  EXPECT_EQ(fs::file_size(take_dir + "/centroids.bin"), size);
  EXPECT_EQ(writer.records(), 1u);
  writer.write(record(1, 1));
  writer.close();
  EXPECT_EQ(readCentroidTake(take_dir).records.size(), 2u);
}

TEST_F(CentroidRecordingTest, CreatedUtcIsFilledWhenEmptyAndKeptOtherwise) {
  writeTake(dir("a"), sampleInfo(1), {});
  const std::string stamp = readCentroidTake(dir("a")).info.created_utc;
  ASSERT_EQ(stamp.size(), 20u) << stamp;  // 2026-01-02T03:04:05Z
  EXPECT_EQ(stamp[10], 'T');
  EXPECT_EQ(stamp.back(), 'Z');
  TakeInfo info = sampleInfo(1);
  info.created_utc = "2025-06-01T12:00:00Z";
  writeTake(dir("b"), info, {});
  EXPECT_EQ(readCentroidTake(dir("b")).info.created_utc, "2025-06-01T12:00:00Z");
}

TEST_F(CentroidRecordingTest, GroupByTrigger) {
  CentroidTake take;
  take.info = sampleInfo(3);
  // File order is arrival order, not trigger order; camera 2 misses trigger 5, camera
  // 1's frame of trigger 7 is bad, and camera 0 has a second good record for 5.
  take.records = {
      record(0, 7),        // 0
      record(1, 7, 2),     // 1: MissingPackets: left out
      record(0, 5),        // 2
      record(1, 5),        // 3
      record(2, 7),        // 4
      record(0, 5),        // 5: a duplicate; the first (2) is kept
      record(2, 9, 1),     // 6: Timeout, and the only record of trigger 9
      record(1, 3),        // 7
  };
  const std::vector<TriggerSet> sets = groupByTrigger(take);
  ASSERT_EQ(sets.size(), 3u);
  EXPECT_EQ(sets[0].trigger_sequence, 3u);
  EXPECT_EQ(sets[0].record_of_camera, (std::vector<int>{-1, 7, -1}));
  EXPECT_EQ(sets[1].trigger_sequence, 5u);
  EXPECT_EQ(sets[1].record_of_camera, (std::vector<int>{2, 3, -1}));
  EXPECT_EQ(sets[2].trigger_sequence, 7u);
  EXPECT_EQ(sets[2].record_of_camera, (std::vector<int>{0, -1, 4}));

  EXPECT_TRUE(groupByTrigger(CentroidTake{sampleInfo(2), {}, false}).empty());
  take.records.push_back(record(3, 1));
  EXPECT_THROW(groupByTrigger(take), TakeError);
}

TEST_F(CentroidRecordingTest, TakeJsonErrorsNameTheField) {
  const std::string take_dir = dir("take");
  writeTake(take_dir, sampleInfo(2), {record(0, 1)});
  const std::string json_path = take_dir + "/take.json";
  nlohmann::json good;
  {
    std::ifstream in(json_path);
    good = nlohmann::json::parse(in);
  }
  EXPECT_EQ(good["format"], "mocaprig-take");
  EXPECT_EQ(good["version"], 1);
  EXPECT_TRUE(good["notes"].is_object());
  auto put = [&](const nlohmann::json& j) {
    std::ofstream out(json_path, std::ios::trunc);
    out << j.dump(2);
  };
  auto expectField = [&](const std::string& field, const std::string& fragment) {
    try {
      readCentroidTake(take_dir);
      ADD_FAILURE() << "read a broken take.json (" << field << ")";
    } catch (const TakeError& e) {
      const std::string expected = json_path + ": field '" + field + "'";
      EXPECT_NE(std::string(e.what()).find(expected), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
    }
  };
  for (const char* key : {"format", "version", "kind", "frame_rate_hz", "cameras"}) {
    SCOPED_TRACE(key);
    nlohmann::json j = good;
    j.erase(key);
    put(j);
    expectField(key, "missing");
  }
  for (const char* key : {"name", "width", "height"}) {
    SCOPED_TRACE(key);
    nlohmann::json j = good;
    j["cameras"][1].erase(key);
    put(j);
    expectField(std::string("cameras[1].") + key, "missing");
  }
  nlohmann::json j = good;
  j["version"] = 2;
  put(j);
  expectField("version", "unsupported version 2");
  j = good;
  j["format"] = "something-else";
  put(j);
  expectField("format", "mocaprig-take");
  j = good;
  j["frame_rate_hz"] = -120;
  put(j);
  expectField("frame_rate_hz", "> 0");
  j = good;
  j["cameras"][0]["width"] = "wide";
  put(j);
  expectField("cameras[0].width", "integer");
  j = good;
  j["cameras"].push_back(good["cameras"][0]);  // 3 cameras listed, the file says 2; also a duplicate name
  j["cameras"][2]["name"] = "cam2";
  put(j);
  expectTakeError(take_dir, take_dir + "/centroids.bin", 12, "camera_count");
  // backend_id and created_utc are optional.
  j = good;
  j["cameras"][0].erase("backend_id");
  j.erase("created_utc");
  put(j);
  EXPECT_EQ(readCentroidTake(take_dir).info.cameras[0].backend_id, "");

  {
    std::ofstream out(json_path, std::ios::trunc);
    out << "{ \"format\": \"mocaprig-take\", ";  // cut short
  }
  try {
    readCentroidTake(take_dir);
    ADD_FAILURE();
  } catch (const TakeError& e) {
    EXPECT_NE(std::string(e.what()).find(json_path + ": not valid JSON"), std::string::npos) << e.what();
  }
  fs::remove(json_path);
  try {
    readCentroidTake(take_dir);
    ADD_FAILURE();
  } catch (const TakeError& e) {
    EXPECT_NE(std::string(e.what()).find(json_path + ": cannot open"), std::string::npos) << e.what();
  }
  put(good);
  fs::remove(take_dir + "/centroids.bin");
  try {
    readCentroidTake(take_dir);
    ADD_FAILURE();
  } catch (const TakeError& e) {
    EXPECT_NE(std::string(e.what()).find(take_dir + "/centroids.bin: cannot open"), std::string::npos) << e.what();
  }
}

TEST_F(CentroidRecordingTest, HundredThousandRecordsReadInOnePass) {
  // No timing assertion: the figure is printed so that a quadratic reader shows.
  const std::string take_dir = dir("take");
  const int kRecords = 100'000;
  auto t0 = std::chrono::steady_clock::now();
  {
    CentroidRecordingWriter writer(take_dir, sampleInfo(4));
    for (int i = 0; i < kRecords; ++i) writer.write(record(i % 4, static_cast<std::uint64_t>(i / 4), 0, 1 + i % 6));
  }
  auto t1 = std::chrono::steady_clock::now();
  const CentroidTake take = readCentroidTake(take_dir);
  auto t2 = std::chrono::steady_clock::now();
  ASSERT_EQ(take.records.size(), static_cast<std::size_t>(kRecords));
  EXPECT_FALSE(take.truncated_tail);
  expectSameRecord(take.records[kRecords - 1], record((kRecords - 1) % 4, (kRecords - 1) / 4, 0, 1 + (kRecords - 1) % 6));
  const auto sets = groupByTrigger(take);
  auto t3 = std::chrono::steady_clock::now();
  EXPECT_EQ(sets.size(), static_cast<std::size_t>(kRecords / 4));
  using ms = std::chrono::duration<double, std::milli>;
  std::cout << "[ figures  ] " << kRecords << " records, " << fs::file_size(take_dir + "/centroids.bin") / 1024
            << " KiB: write " << ms(t1 - t0).count() << " ms, read " << ms(t2 - t1).count() << " ms, group "
            << ms(t3 - t2).count() << " ms\n";
}

}  // namespace
}  // namespace mocap::formats
