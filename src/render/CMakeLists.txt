add_library(shiftstack_render STATIC
  builtin_scenes.cpp
  scene.cpp
  renderer.cpp
)
target_link_libraries(shiftstack_render PUBLIC shiftstack_core glm::glm PRIVATE embree TBB::tbb)
target_compile_options(shiftstack_render PRIVATE -O3)
target_include_directories(shiftstack_render PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
