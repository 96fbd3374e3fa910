// Backends and the manager that enumerates cameras across them.
//
// A backend is one transport (the simulator, Aravis's GenICam cameras, a libusb
// camera class). The application registers the backends it links; drivers/ never
// depends on any of them.
#pragma once

#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "drivers/camera.h"

namespace mocap::drivers {

class Backend {
 public:
  virtual ~Backend() = default;
  // Short lower-case name, the prefix of every camera id: "sim", "aravis", "usb".
  virtual std::string_view name() const = 0;
  // Cameras present now. Ids are "<name>:<device id>".
  virtual std::vector<CameraInfo> enumerate() = 0;
  // Opens a camera by its full id; nullptr and *error when it cannot.
  virtual std::unique_ptr<Camera> open(std::string_view id, std::string* error) = 0;
};

class CameraManager {
 public:
  // Takes ownership. Throws std::invalid_argument if the name is already taken.
  void addBackend(std::unique_ptr<Backend> backend);
  Backend* backend(std::string_view name) const;
  std::vector<std::string> backendNames() const;

  // Every camera of every backend, in registration order.
  std::vector<CameraInfo> enumerate() const;
  // Opens "<backend>:<device id>"; an id without a backend prefix is looked up
  // across all backends. nullptr and *error naming the id when not found.
  std::unique_ptr<Camera> open(std::string_view id, std::string* error) const;

 private:
  std::vector<std::unique_ptr<Backend>> backends_;
};

}  // namespace mocap::drivers
