# Included by the package's CMakeLists.txt (inside if(CATKIN_ENABLE_TESTING)): the regression gtest
# of the fuzz harnesses. It compiles the harness files themselves (GNL_FUZZ_NO_MAIN: no libFuzzer
# entry point) with the main tree's compiler and replays test/fuzz/regressions/ and
# test/fuzz/corpus/ through them. The fuzzers proper build with clang in _build_fuzz/ (scripts/fuzz).
set(GNL_FUZZ_DIR ${CMAKE_CURRENT_LIST_DIR})
gnl_add_gtest(test_fuzz_regressions
  ${GNL_FUZZ_DIR}/test_fuzz_regressions.cpp
  ${GNL_FUZZ_DIR}/fuzz_node_map.cpp
  ${GNL_FUZZ_DIR}/fuzz_camera_yaml.cpp
  ${GNL_FUZZ_DIR}/fuzz_payload.cpp
  ${GNL_FUZZ_DIR}/fuzz_ros_image.cpp
  ${GNL_FUZZ_DIR}/fuzz_pipeline.cpp
  src/nodelets/ros_conversions.cpp
  TIMEOUT 240)
if(TARGET ${PROJECT_NAME}_test_fuzz_regressions)
  target_compile_definitions(${PROJECT_NAME}_test_fuzz_regressions PRIVATE GNL_FUZZ_NO_MAIN
                             GNL_FUZZ_DATA_DIR="${GNL_FUZZ_DIR}")
  target_include_directories(${PROJECT_NAME}_test_fuzz_regressions PRIVATE ${GNL_FUZZ_DIR} src/nodelets)
  add_dependencies(${PROJECT_NAME}_test_fuzz_regressions ${PROJECT_NAME}_generate_messages_cpp)
  target_link_libraries(${PROJECT_NAME}_test_fuzz_regressions ${PROJECT_NAME}_core ${catkin_LIBRARIES} yaml-cpp gtest_main)
endif()
