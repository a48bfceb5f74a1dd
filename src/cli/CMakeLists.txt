add_executable(shiftstack main.cpp)
target_link_libraries(shiftstack PRIVATE shiftstack_stream CLI11::CLI11)
set_target_properties(shiftstack PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR})
