# The simulated rig: a backend of drivers/ plus subjects with ground truth.
mocap_library(mocap_sim_devices LINKS mocap_drivers mocap_triangulation Eigen3::Eigen spdlog::spdlog)
