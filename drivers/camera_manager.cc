#include "drivers/camera_manager.h"

#include <stdexcept>

namespace mocap::drivers {

void CameraManager::addBackend(std::unique_ptr<Backend> backend) {
  if (!backend) throw std::invalid_argument("CameraManager::addBackend: null backend");
  if (this->backend(backend->name()))
    throw std::invalid_argument("CameraManager::addBackend: a backend named '" +
                                std::string(backend->name()) + "' is already registered");
  backends_.push_back(std::move(backend));
}

Backend* CameraManager::backend(std::string_view name) const {
  for (const auto& b : backends_)
    if (b->name() == name) return b.get();
  return nullptr;
}

std::vector<std::string> CameraManager::backendNames() const {
  std::vector<std::string> names;
  for (const auto& b : backends_) names.emplace_back(b->name());
  return names;
}

std::vector<CameraInfo> CameraManager::enumerate() const {
  std::vector<CameraInfo> all;
  for (const auto& b : backends_) {
    std::vector<CameraInfo> cams = b->enumerate();
    all.insert(all.end(), cams.begin(), cams.end());
  }
  return all;
}

std::unique_ptr<Camera> CameraManager::open(std::string_view id, std::string* error) const {
  const std::size_t colon = id.find(':');
  if (colon != std::string_view::npos) {
    if (Backend* b = backend(id.substr(0, colon))) return b->open(id, error);
  }
  for (const auto& b : backends_) {
    for (const CameraInfo& info : b->enumerate()) {
      if (info.id == id || info.serial == id || info.id.substr(info.id.find(':') + 1) == id)
        return b->open(info.id, error);
    }
  }
  std::string known;
  for (const CameraInfo& info : enumerate()) known += (known.empty() ? "" : ", ") + info.id;
  *error = "no camera with id '" + std::string(id) + "' (present: " +
           (known.empty() ? "none" : known) + ")";
  return nullptr;
}

}  // namespace mocap::drivers
