# libFuzzer harnesses. Short, seeded runs are CTest tests; scripts/fuzz.sh runs them long.
# New inputs go to a corpus folder in the build tree, the committed seeds are read only.
foreach(name fuzz_pass_header fuzz_passes_json fuzz_scene_file fuzz_filter fuzz_pass_values
             fuzz_camera)
  add_executable(${name} ${name}.cpp)
  target_link_libraries(${name} PRIVATE shiftstack_stream OpenEXR::OpenEXR)
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
  set_target_properties(${name} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
  file(MAKE_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR}/corpus_${name})
  add_test(NAME Fuzz.${name}
           COMMAND ${name} -seed=1 -runs=1500 -max_len=65536 -timeout=20
                   -artifact_prefix=${CMAKE_CURRENT_BINARY_DIR}/
                   ${CMAKE_CURRENT_BINARY_DIR}/corpus_${name}
                   ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${name})
  set_tests_properties(Fuzz.${name} PROPERTIES TIMEOUT 600)
endforeach()
