// Where the application registers its camera backends.
#pragma once

#include "drivers/camera_manager.h"

namespace mocap::apps {

// Registers every backend this build has: the simulated rig (with `sim_cameras`
// cameras, the default scene) — the Aravis and USB backends join here.
void registerBackends(drivers::CameraManager* manager, int sim_cameras);

}  // namespace mocap::apps
