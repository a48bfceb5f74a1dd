add_library(shiftstack_filter STATIC filter.cpp metrics.cpp)
target_link_libraries(shiftstack_filter PUBLIC shiftstack_core PRIVATE TBB::tbb)
target_compile_options(shiftstack_filter PRIVATE -O3)
target_include_directories(shiftstack_filter PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
