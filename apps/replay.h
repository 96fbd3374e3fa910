// `mocap replay TAKE`: the live pipeline's core run again on a take's recorded
// centroids — the same sets, in the same order, with the same settings — so its
// results equal the live run's bit for bit (the results digest in report.json says
// so). A take cut short (a crash, a kill) replays up to its last intact chunk, with
// the damage reported; a damaged chunk in the middle is stepped over and named.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "formats/centroid_recording.h"

namespace mocap::apps {

struct ReplayOptions {
  std::string take;
  std::string model_path;  // "" = the take's model.yaml, if any
  std::string out;         // "" = TAKE/replay
};

struct ReplaySummary {
  std::uint64_t sets = 0, dropped_sets = 0, partial_sets = 0;
  std::uint64_t digest = 0;
  bool live_digest_known = false;  // report.json exists (the live run finished)
  std::uint64_t live_digest = 0;
  bool model_as_recorded = true;   // the take's own model (digest comparable)
  double markers_per_set = 0;
  std::vector<formats::TakeDamage> damage;
  bool truncated_tail = false;
  std::string c3d_path;            // written when the take is calibrated
  std::vector<std::string> joints;
};

// Throws formats::TakeError / std::runtime_error naming the file and the field.
ReplaySummary replayTake(const ReplayOptions& options);

}  // namespace mocap::apps
