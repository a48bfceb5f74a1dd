cmake_minimum_required(VERSION 3.20)
project(shiftstack VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "" FORCE)
endif()

option(SHIFTSTACK_BUILD_TESTS "Build the GoogleTest suite" ON)
set(SHIFTSTACK_SANITIZE "" CACHE STRING "Sanitizers to build with, e.g. address,undefined")
option(SHIFTSTACK_FUZZ "Build the libFuzzer harnesses (needs clang)" OFF)

if(SHIFTSTACK_SANITIZE)
  add_compile_options(-fsanitize=${SHIFTSTACK_SANITIZE} -fno-omit-frame-pointer
                      -fno-sanitize-recover=all)
  add_link_options(-fsanitize=${SHIFTSTACK_SANITIZE})
  if(SHIFTSTACK_SANITIZE MATCHES "undefined")
    # oneTBB's flow graph downcasts task memory before the object is constructed
    # (_flow_graph_impl.h), which UBSan's vptr check reports; the check is off for that reason.
    add_compile_options(-fno-sanitize=vptr)
    add_link_options(-fno-sanitize=vptr)
  endif()
endif()
if(SHIFTSTACK_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "SHIFTSTACK_FUZZ needs clang (e.g. -DCMAKE_CXX_COMPILER=clang++-14)")
  endif()
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

# Results must not depend on how the compiler contracts multiply-adds (vector and scalar paths of
# the kernels must agree bit for bit), so contraction is off everywhere.
add_compile_options(-Wall -Wextra -ffp-contract=off)
# GCC 12 (Debian 12's) warns -Wrestrict inside std::string's own copies, with sizes of exabytes at
# negative offsets (its bugs 105329 and 105651, false positives). Off for GCC 12 only.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU" AND CMAKE_CXX_COMPILER_VERSION VERSION_GREATER_EQUAL 12
   AND CMAKE_CXX_COMPILER_VERSION VERSION_LESS 13)
  add_compile_options(-Wno-restrict)
endif()

find_package(OpenEXR CONFIG REQUIRED)
find_package(OpenImageIO CONFIG REQUIRED)
find_package(TBB CONFIG REQUIRED)
find_package(embree 3 CONFIG REQUIRED)
find_package(glm CONFIG REQUIRED)
find_package(PkgConfig REQUIRED)
# ZIP pass chunks: libdeflate inflates 2-3x faster than zlib (src/stream/exr_chunk.h)
pkg_check_modules(libdeflate REQUIRED IMPORTED_TARGET libdeflate)
find_package(PNG REQUIRED)  # the tests read the previews back with libpng (they are written by pass_io.cpp)
find_package(nlohmann_json CONFIG REQUIRED)
find_package(CLI11 CONFIG REQUIRED)
find_package(tinyobjloader CONFIG REQUIRED)  # OBJ/MTL scenes
find_package(TinyGLTF CONFIG REQUIRED)       # glTF 2.0 scenes

# Dependency direction (checked by the link graph): cli -> stream -> {render, filter} -> core.
add_subdirectory(src/core)
add_subdirectory(src/render)
add_subdirectory(src/filter)
add_subdirectory(src/stream)
add_subdirectory(src/cli)

if(SHIFTSTACK_BUILD_TESTS OR SHIFTSTACK_FUZZ)
  enable_testing()
endif()
if(SHIFTSTACK_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(SHIFTSTACK_FUZZ)
  add_subdirectory(fuzz)
endif()
if(NOT SHIFTSTACK_FUZZ)
  add_subdirectory(bench)
endif()
