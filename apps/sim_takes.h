// Takes recorded from the simulated rig through the driver interface: the cameras
// render frames, blobs are detected (and masked), and every camera frame becomes a
// record of the take's centroid recording (formats/centroid_recording.h), exactly
// what a capture from real cameras writes.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "acquisition/image_mask.h"
#include "drivers/camera_manager.h"
#include "formats/centroid_recording.h"
#include "sim_devices/sim_backend.h"

namespace mocap::apps {

// Opens every camera the manager enumerates, configured for the rig's hardware
// trigger at fps with `buffers` buffers each. Throws std::runtime_error naming the
// camera that failed.
std::vector<std::unique_ptr<drivers::Camera>> openTriggeredCameras(drivers::CameraManager* manager,
                                                                  double fps, int buffers = 16);

struct SimTakeSummary {
  std::uint64_t triggers = 0;        // frame sets requested
  std::uint64_t records = 0;         // camera frames written
  std::uint64_t centroids = 0;       // written, after masking
  std::uint64_t masked = 0;          // blobs the masks removed
  std::uint64_t bad_frames = 0;      // records with a non-good status
};

// The scenario that a calibration take of `kind` shows: mask -> empty volume,
// wand -> wand, floor -> lframe; any other kind is a subject scenario.
std::string scenarioForTake(const std::string& kind);

// Records `seconds` of the simulated rig (rig_options.scenario is set from kind)
// into take_dir. masks[c] (when masks is not empty) is applied to camera c's blobs.
// Throws formats::TakeError when take_dir already holds a take and
// std::runtime_error on capture failures.
SimTakeSummary recordSimTake(sim::SimRigOptions rig_options, const std::string& kind, double seconds,
                             const std::string& take_dir, const std::vector<ImageMask>& masks = {});

// A folder name under `parent` for a new take of `kind` that does not exist yet:
// parent/KIND-take, then parent/KIND-take-2, ...
std::string freshTakeDir(const std::string& parent, const std::string& kind);

}  // namespace mocap::apps
