add_library(shiftstack_render STATIC
  builtin_scenes.cpp
  scene.cpp
  scene_files.cpp
  image_sampler.cpp
  renderer.cpp
)
target_link_libraries(shiftstack_render PUBLIC shiftstack_core glm::glm
                      PRIVATE embree TBB::tbb tinyobjloader::tinyobjloader TinyGLTF::TinyGLTF
                              nlohmann_json::nlohmann_json ${CMAKE_DL_LIBS})
target_compile_options(shiftstack_render PRIVATE -O3)
target_include_directories(shiftstack_render PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
# Where image_sampler.cpp looks for the plugin last (beside the executable comes first).
target_compile_definitions(shiftstack_render
                           PRIVATE SHIFTSTACK_PLUGIN_BUILD_DIR="${CMAKE_BINARY_DIR}")

# OpenImageIO's TextureSystem in a module loaded with dlopen only when a scene has image
# textures: linked into the executable, OpenImageIO cost every process 120 MB of RSS at start-up.
add_library(shiftstack_oiio MODULE oiio_plugin.cpp)
target_link_libraries(shiftstack_oiio PRIVATE OpenImageIO::OpenImageIO)
set_target_properties(shiftstack_oiio PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR})
add_dependencies(shiftstack_render shiftstack_oiio)
