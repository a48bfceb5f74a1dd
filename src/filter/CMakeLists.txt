add_library(shiftstack_filter STATIC filter.cpp adaptive.cpp adaptive_reference.cpp kernel_common.cpp metrics.cpp restore.cpp coarse.cpp)
target_link_libraries(shiftstack_filter PUBLIC shiftstack_core PRIVATE TBB::tbb)
# -fno-math-errno / -fno-trapping-math let GCC vectorise sqrt and the branch-free selects; they
# change no result (IEEE semantics stay, only errno and FP-exception flags are not kept).
# -fno-thread-jumps: GCC 12 threads the kernel's "is this tap finite" selects into branches in
# most of its 24 variants, which then do not vectorise (5x slower; bench_filter_kernel's
# BM_FastFeatures shows it); a control-flow pass only, no arithmetic changes.
target_compile_options(shiftstack_filter PRIVATE -O3 -fno-math-errno -fno-trapping-math
                                                 $<$<CXX_COMPILER_ID:GNU>:-fno-thread-jumps>)
target_include_directories(shiftstack_filter PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
