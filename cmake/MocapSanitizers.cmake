# Sanitizer builds (`make sanitize`, README "Sanitizers").
#
#   MOCAP_SANITIZE=ON         AddressSanitizer + UndefinedBehaviorSanitizer, every target.
#   MOCAP_SANITIZE_THREAD=ON  ThreadSanitizer, every target (tests/ then defines only the
#                             acquisition tests).
#
# Every library and program of the build is instrumented; the system libraries (OpenCV,
# Ceres, Aravis/glib, libusb, spdlog, yaml-cpp) are not. The optimisation and debug
# levels come from the build type (`make sanitize` uses -O1 -g1: line tables are all a
# report needs).
#
# mocap_sanitizer_test_env(OUT [ASAN_OPTION ...]) sets OUT to the "VAR=value" list the
# test programs run with (tests/CMakeLists.txt passes it to `env`), so that a report
# fails the test; the extra arguments are appended to ASAN_OPTIONS.

option(MOCAP_SANITIZE "Build with ASan+UBSan" OFF)
option(MOCAP_SANITIZE_THREAD "Build with ThreadSanitizer" OFF)
if(MOCAP_SANITIZE AND MOCAP_SANITIZE_THREAD)
  message(FATAL_ERROR "MOCAP_SANITIZE (ASan+UBSan) and MOCAP_SANITIZE_THREAD (TSan) "
                      "cannot be combined: use one build directory for each")
endif()

set(MOCAP_SANITIZER_DIR ${CMAKE_CURRENT_LIST_DIR}/../tests/sanitizers)
get_filename_component(MOCAP_SANITIZER_DIR ${MOCAP_SANITIZER_DIR} ABSOLUTE)

if(MOCAP_SANITIZE)
  # float-cast-overflow is undefined behaviour that -fsanitize=undefined leaves out (a
  # NaN or huge pixel coordinate converted to an index). -fno-sanitize-recover: the
  # first report ends the program, so it fails its test.
  add_compile_options(-fsanitize=address,undefined,float-cast-overflow
                      -fno-omit-frame-pointer -fno-sanitize-recover=all)
  add_link_options(-fsanitize=address,undefined,float-cast-overflow)
  # Under __SANITIZE_ADDRESS__ Eigen stops trusting glibc's 16-byte aligned malloc and
  # stores its own offset before each block; a block that the (uninstrumented) Ceres
  # library allocates and our code frees, or the reverse, is then misread as a
  # heap-buffer-overflow. glibc's malloc is 16-byte aligned on x86-64, which is all
  # Eigen asks for here (no -mavx), so tell Eigen so on both sides.
  add_compile_definitions(EIGEN_MALLOC_ALREADY_ALIGNED=1)
elseif(MOCAP_SANITIZE_THREAD)
  add_compile_options(-fsanitize=thread -fno-omit-frame-pointer)
  add_link_options(-fsanitize=thread)
endif()

function(mocap_sanitizer_test_env out)
  set(asan_options ${ARGN})
  set(env)
  if(MOCAP_SANITIZE)
    # abort_on_error: a report ends the program with SIGABRT, not exit status 1, which
    # is what `mocap` itself returns on bad input: a whole-system test that runs `mocap`
    # and expects a failure still sees the report as an abnormal end.
    # detect_leaks: LeakSanitizer at exit (the default on x86-64 Linux; said here).
    # check_initialization_order/strict_init_order: static initialisers that read
    # another file's globals. strict_string_checks: str* arguments read to their end.
    list(PREPEND asan_options halt_on_error=1 abort_on_error=1 detect_leaks=1
         check_initialization_order=1 strict_init_order=1 strict_string_checks=1)
    list(APPEND env
         "UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1:abort_on_error=1"
         "LSAN_OPTIONS=suppressions=${MOCAP_SANITIZER_DIR}/lsan.supp:print_suppressions=0")
  elseif(MOCAP_SANITIZE_THREAD)
    # halt_on_error: the first race ends the test (later reports are mostly its echoes).
    # second_deadlock_stack: both stacks of a lock-order inversion. history_size=4:
    # remember more of the past accesses so both stacks of a race are restored.
    list(APPEND env
         "TSAN_OPTIONS=halt_on_error=1:abort_on_error=1:second_deadlock_stack=1:history_size=4:suppressions=${MOCAP_SANITIZER_DIR}/tsan.supp")
  endif()
  if(asan_options)
    string(JOIN ":" joined ${asan_options})
    list(PREPEND env "ASAN_OPTIONS=${joined}")
  endif()
  set(${out} ${env} PARENT_SCOPE)
endfunction()
