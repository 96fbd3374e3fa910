# Pure math: Eigen and Ceres only. No I/O, no logging.
mocap_library(mocap_fitting LINKS Eigen3::Eigen Ceres::ceres)
