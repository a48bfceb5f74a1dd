add_library(shiftstack_stream STATIC
  atomic_file.cpp
  pass_io.cpp
  exr_chunk.cpp
  png_deflate.cpp
  render_job.cpp
  block_pool.cpp
  band_cache.cpp
  filter_job.cpp
  run_job.cpp
  eval.cpp
  error_log.cpp
)
target_link_libraries(shiftstack_stream
  PUBLIC shiftstack_core shiftstack_render shiftstack_filter
  PRIVATE OpenEXR::OpenEXR OpenEXR::OpenEXRCore PkgConfig::libdeflate TBB::tbb nlohmann_json::nlohmann_json)
target_include_directories(shiftstack_stream PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
