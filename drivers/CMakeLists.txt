# The camera interface and the backend registry. Never links a backend's
# implementation (the application registers them).
mocap_library(mocap_drivers LINKS spdlog::spdlog Threads::Threads)
