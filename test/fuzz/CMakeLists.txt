# libFuzzer harnesses (issue 11), a standalone project: scripts/fuzz configures it with clang++-14
# into _build_fuzz/. The core sources each harness needs are compiled here again, instrumented
# (-fsanitize=fuzzer-no-link,address,undefined); Debian's OpenCV, yaml-cpp, libdmtx, zxing-cpp and
# ROS libraries are gcc-built and linked as they are (not instrumented: the harnesses check the
# extents of what those return themselves). The same harness files build into the main tree's
# regression gtest (regressions.cmake) with GNL_FUZZ_NO_MAIN.
cmake_minimum_required(VERSION 3.16)
project(ground_node_localization_fuzz CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  message(FATAL_ERROR "the fuzzers need clang (libFuzzer): configure with -DCMAKE_CXX_COMPILER=clang++-14")
endif()
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()

get_filename_component(GNL_ROOT ${CMAKE_CURRENT_SOURCE_DIR}/../.. ABSOLUTE)

find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs features2d calib3d flann)
find_package(yaml-cpp REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(DMTX REQUIRED IMPORTED_TARGET libdmtx)
find_package(ZXing QUIET)

# UB is fatal (else UBSan only prints and the fuzzer does not keep the input). vptr is left out:
# it needs RTTI of every polymorphic type, and the gcc-built libraries' types trip it falsely.
set(GNL_SANITIZE -fsanitize=address,undefined -fno-sanitize=vptr -fno-sanitize-recover=all)
add_compile_options(-g -fno-omit-frame-pointer -Wall -Wno-unused-parameter)

# --- The core, instrumented ------------------------------------------------------------------------
add_library(gnl_fuzz_core STATIC
  ${GNL_ROOT}/src/core/node_model.cpp
  ${GNL_ROOT}/src/core/spatial_index.cpp
  ${GNL_ROOT}/src/core/node_map.cpp
  ${GNL_ROOT}/src/core/pipeline_types.cpp
  ${GNL_ROOT}/src/core/pose_covariance.cpp
  ${GNL_ROOT}/src/core/camera_model.cpp
  ${GNL_ROOT}/src/core/datamatrix_encoder.cpp
  ${GNL_ROOT}/src/core/node_detector.cpp
  ${GNL_ROOT}/src/core/code_reader.cpp
  ${GNL_ROOT}/src/core/zxing_decoder.cpp
  ${GNL_ROOT}/src/core/grid_finder.cpp
  ${GNL_ROOT}/src/core/pose_estimator.cpp
  ${GNL_ROOT}/src/core/pipeline.cpp
)
target_include_directories(gnl_fuzz_core PUBLIC ${GNL_ROOT}/include ${OpenCV_INCLUDE_DIRS})
target_compile_options(gnl_fuzz_core PRIVATE -fsanitize=fuzzer-no-link ${GNL_SANITIZE})
target_link_libraries(gnl_fuzz_core PUBLIC ${OpenCV_LIBS} yaml-cpp PkgConfig::DMTX)
if(ZXing_FOUND)
  target_link_libraries(gnl_fuzz_core PUBLIC ZXing::ZXing)
  target_compile_definitions(gnl_fuzz_core PUBLIC GROUND_NODE_LOCALIZATION_HAVE_ZXING=1)
endif()

function(add_fuzzer name)
  add_executable(${name} ${name}.cpp ${ARGN})
  target_compile_options(${name} PRIVATE -fsanitize=fuzzer ${GNL_SANITIZE})
  target_link_options(${name} PRIVATE -fsanitize=fuzzer ${GNL_SANITIZE})
  target_link_libraries(${name} PRIVATE gnl_fuzz_core)
endfunction()

add_fuzzer(fuzz_node_map)
add_fuzzer(fuzz_camera_yaml)
add_fuzzer(fuzz_payload)
add_fuzzer(fuzz_pipeline)

# --- fuzz_ros_image: the nodelets' conversions, with ROS headers and libraries ----------------------
# The package's message headers (ros_conversions.h includes CodeReading.h and NodeRegion.h) are
# generated here with gencpp, so that this tree does not depend on the catkin build.
find_program(GENCPP gen_cpp.py PATHS /usr/lib/gencpp NO_DEFAULT_PATH)
find_program(PYTHON3 python3 PATHS /usr/bin NO_DEFAULT_PATH)
set(GNL_MSG_OUT ${CMAKE_CURRENT_BINARY_DIR}/msg_include/ground_node_localization)
set(GNL_MSG_HEADERS)
foreach(msg Code CodeReading NodeRegion NodeDetection)
  add_custom_command(OUTPUT ${GNL_MSG_OUT}/${msg}.h
    COMMAND ${PYTHON3} ${GENCPP} ${GNL_ROOT}/msg/${msg}.msg -Iground_node_localization:${GNL_ROOT}/msg
            -Istd_msgs:/usr/share/std_msgs/msg -Igeometry_msgs:/usr/share/geometry_msgs/msg
            -Isensor_msgs:/usr/share/sensor_msgs/msg -p ground_node_localization -o ${GNL_MSG_OUT}
            -e /usr/share/gencpp
    DEPENDS ${GNL_ROOT}/msg/${msg}.msg
    COMMENT "gencpp ${msg}.msg" VERBATIM)
  list(APPEND GNL_MSG_HEADERS ${GNL_MSG_OUT}/${msg}.h)
endforeach()
add_custom_target(gnl_fuzz_messages DEPENDS ${GNL_MSG_HEADERS})

set(GNL_ROS_LIBS)
foreach(lib cv_bridge roscpp_serialization rostime cpp_common console_bridge)
  find_library(GNL_LIB_${lib} ${lib} REQUIRED)
  list(APPEND GNL_ROS_LIBS ${GNL_LIB_${lib}})
endforeach()
find_package(Boost REQUIRED COMPONENTS system thread)

add_fuzzer(fuzz_ros_image ${GNL_ROOT}/src/nodelets/ros_conversions.cpp)
add_dependencies(fuzz_ros_image gnl_fuzz_messages)
target_include_directories(fuzz_ros_image PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/msg_include ${GNL_ROOT}/src/nodelets)
target_link_libraries(fuzz_ros_image PRIVATE ${GNL_ROS_LIBS} Boost::system Boost::thread)
