mocap_library(mocap_acquisition LINKS mocap_drivers Threads::Threads)
