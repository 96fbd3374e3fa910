mocap_library(mocap_acquisition LINKS mocap_drivers Eigen3::Eigen Threads::Threads spdlog::spdlog)
