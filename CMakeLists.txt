cmake_minimum_required(VERSION 3.20)
project(shiftstack VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "" FORCE)
endif()

option(SHIFTSTACK_BUILD_TESTS "Build the GoogleTest suite" ON)

# Results must not depend on how the compiler contracts multiply-adds (vector and scalar paths of
# the kernels must agree bit for bit), so contraction is off everywhere.
add_compile_options(-Wall -Wextra -ffp-contract=off)

find_package(OpenEXR CONFIG REQUIRED)
find_package(OpenImageIO CONFIG REQUIRED)
find_package(TBB CONFIG REQUIRED)
find_package(embree 3 CONFIG REQUIRED)
find_package(glm CONFIG REQUIRED)
find_package(PNG REQUIRED)  # previews; see src/stream/pass_io.cpp for why not OpenImageIO
find_package(nlohmann_json CONFIG REQUIRED)
find_package(CLI11 CONFIG REQUIRED)

# Dependency direction (checked by the link graph): cli -> stream -> {render, filter} -> core.
add_subdirectory(src/core)
add_subdirectory(src/render)
add_subdirectory(src/filter)
add_subdirectory(src/stream)
add_subdirectory(src/cli)

if(SHIFTSTACK_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
add_subdirectory(bench)
