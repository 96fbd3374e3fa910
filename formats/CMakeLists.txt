mocap_library(mocap_formats LINKS mocap_triangulation Eigen3::Eigen yaml-cpp nlohmann_json::nlohmann_json)
