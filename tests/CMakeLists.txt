find_package(GTest REQUIRED)
include(GoogleTest)

function(shiftstack_test name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE shiftstack_stream shiftstack_filter GTest::gtest_main
                        TBB::tbb OpenEXR::OpenEXR)
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_definitions(${name} PRIVATE SHIFTSTACK_BIN="$<TARGET_FILE:shiftstack>")
  add_dependencies(${name} shiftstack)
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 600 ${SHIFTSTACK_TEST_PROPERTIES})
endfunction()

shiftstack_test(test_core test_core.cpp)
shiftstack_test(test_render test_render.cpp)
shiftstack_test(test_pass_io test_pass_io.cpp)
target_link_libraries(test_pass_io PRIVATE PNG::PNG)
shiftstack_test(test_cli test_cli.cpp)
shiftstack_test(test_filter test_filter.cpp)
shiftstack_test(test_filter_job test_filter_job.cpp)
shiftstack_test(test_run test_run.cpp)
shiftstack_test(test_stiff test_stiff.cpp)
# These load OpenImageIO (image textures), whose threads are still alive at exit, where
# LeakSanitizer's stop-the-world tracer then crashes now and then ("Tracer caught signal 11",
# an ASan build only): leak checking is off for them, every other sanitizer check stays on.
set(SHIFTSTACK_TEST_PROPERTIES ENVIRONMENT "ASAN_OPTIONS=detect_leaks=0")
shiftstack_test(test_scene_files test_scene_files.cpp)
unset(SHIFTSTACK_TEST_PROPERTIES)

add_test(NAME Metrics.MatchScikitImage
         COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/check_metrics_skimage.py
                 $<TARGET_FILE:shiftstack>)

# The kernels' hot loops vectorise (GCC's reports; not under sanitizers, whose checks add
# branches).
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND NOT SHIFTSTACK_SANITIZE)
  add_test(NAME Kernels.HotLoopsVectorise
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/check_vectorised.sh ${CMAKE_CXX_COMPILER}
                   ${PROJECT_SOURCE_DIR} $<TARGET_PROPERTY:shiftstack_filter,COMPILE_OPTIONS>
           COMMAND_EXPAND_LISTS)
  set_tests_properties(Kernels.HotLoopsVectorise PROPERTIES SKIP_RETURN_CODE 77)
endif()

add_test(NAME Slurm.JobArrayWithWatchingFilter
         COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/test_slurm.sh $<TARGET_FILE:shiftstack>
                 ${PROJECT_SOURCE_DIR})
set_tests_properties(Slurm.JobArrayWithWatchingFilter PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 600)
