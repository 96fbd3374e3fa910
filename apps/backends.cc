#include "apps/backends.h"

#include "sim_devices/sim_backend.h"

namespace mocap::apps {

void registerBackends(drivers::CameraManager* manager, int sim_cameras) {
  sim::SimRigOptions options;
  options.rig.cameras = sim_cameras;
  manager->addBackend(std::make_unique<sim::SimBackend>(std::make_shared<sim::SimRig>(options)));
}

}  // namespace mocap::apps
