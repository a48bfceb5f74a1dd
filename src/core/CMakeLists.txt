add_library(shiftstack_core STATIC
  alloc.cpp
  channels.cpp
  pass_meta.cpp
  progress.cpp
)
target_include_directories(shiftstack_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_definitions(shiftstack_core PUBLIC SHIFTSTACK_VERSION="${PROJECT_VERSION}")
target_link_libraries(shiftstack_core PUBLIC nlohmann_json::nlohmann_json)  # json_file.h
