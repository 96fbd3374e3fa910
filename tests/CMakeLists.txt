include(GoogleTest)
# One test program per *_test.cc. A test beside the code links only that
# folder's library (and what it depends on); tests in tests/ link everything.
set(test_folders drivers acquisition triangulation fitting sim_devices formats)
set(test_sources)
foreach(folder ${test_folders})
  file(GLOB folder_tests CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/${folder}/*_test.cc)
  foreach(src ${folder_tests})
    list(APPEND test_sources "${src}|mocap_${folder}")
  endforeach()
endforeach()
file(GLOB whole_system_tests CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/tests/*_test.cc)
foreach(src ${whole_system_tests})
  list(APPEND test_sources "${src}|mocap_apps")
endforeach()

foreach(entry ${test_sources})
  string(REPLACE "|" ";" parts ${entry})
  list(GET parts 0 src)
  list(GET parts 1 lib)
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE ${lib} GTest::gtest GTest::gtest_main)
  target_compile_definitions(${name} PRIVATE
    MOCAP_TEST_DATA_DIR="${PROJECT_SOURCE_DIR}/tests/data"
    MOCAP_BINARY_DIR="${PROJECT_BINARY_DIR}")
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 900)
endforeach()
