cmake_minimum_required(VERSION 3.16)
project(ground_node_localization)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
add_compile_options(-Wall -Wextra -Wno-unused-parameter)
# scripts/test --sanitize address,undefined | thread builds a tree of its own with these (issue 11).
# Cache variables are named GNL_* and GROUND_NODE_LOCALIZATION_* (upper case, the CMake custom);
# catkin_lint wants the lower-case project name in them.
#catkin_lint: ignore global_var_collision
set(GNL_SANITIZE "" CACHE STRING "Sanitizers to build everything with, e.g. address,undefined or thread")
if(GNL_SANITIZE)
  add_compile_options(-fsanitize=${GNL_SANITIZE} -fno-omit-frame-pointer -fno-sanitize-recover=all -g)
  add_link_options(-fsanitize=${GNL_SANITIZE})
endif()

find_package(catkin REQUIRED COMPONENTS
  cv_bridge diagnostic_msgs diagnostic_updater dynamic_reconfigure geometry_msgs image_transport message_filters
  message_generation nav_msgs nodelet pluginlib rosbag roscpp rosgraph_msgs roslib sensor_msgs std_msgs tf2
  tf2_msgs tf2_ros visualization_msgs xmlrpcpp)
find_package(Boost REQUIRED COMPONENTS program_options thread)  # program_options: the tools' arguments
find_package(nlohmann_json 3 REQUIRED)  # the tools' JSON
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs features2d calib3d flann)
find_package(yaml-cpp REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(DMTX REQUIRED IMPORTED_TARGET libdmtx)

add_message_files(FILES Code.msg CodeReading.msg KeepOut.msg KeepOutArray.msg NodeDetection.msg NodeRegion.msg
                  TrackingState.msg)
generate_messages(DEPENDENCIES geometry_msgs sensor_msgs std_msgs)
generate_dynamic_reconfigure_options(cfg/CodeReader.cfg cfg/NodeDetector.cfg cfg/PoseEstimator.cfg)

# Downstream packages get the core and the simulator (ROS-free C++, OpenCV in their headers), the
# messages and the generated configs. The core's zxing choice is decided inside the library
# (defaultDecoderBackend()), so no compile definition needs exporting.
catkin_package(
  INCLUDE_DIRS include
  LIBRARIES ${PROJECT_NAME}_core ${PROJECT_NAME}_sim
  CATKIN_DEPENDS dynamic_reconfigure geometry_msgs message_runtime sensor_msgs std_msgs
  DEPENDS OpenCV)
# The scripts/ that are not installed are the developer's (setup, test, fuzz, soak, results, ...):
# they run from the source tree, never from an install space.
#catkin_lint: ignore uninstalled_script

# Every target carries the project name, so that none clashes with another package's in a shared
# workspace; executables keep their short file names (rosrun ground_node_localization simulate).
function(gnl_short_output_name target short_name)
  set_target_properties(${target} PROPERTIES OUTPUT_NAME ${short_name})
endfunction()
# catkin_add_gtest under the prefixed target name. The binary keeps that name
# (devel/lib/ground_node_localization/ground_node_localization_NAME): catkin's run_tests calls the
# gtest by its target name, so an OUTPUT_NAME would leave it unfound.
macro(gnl_add_gtest name)
  catkin_add_gtest(${PROJECT_NAME}_${name} ${ARGN})
endmacro()

# --- Core: every algorithm, ROS-free (std, OpenCV, libdmtx, yaml-cpp) ---------------------------
add_library(${PROJECT_NAME}_core
  src/core/camera_model.cpp
  src/core/code_matcher.cpp
  src/core/code_reader.cpp
  src/core/datamatrix_encoder.cpp
  src/core/exposure_estimator.cpp
  src/core/grid_blur_fit.cpp
  src/core/grid_finder.cpp
  src/core/localizer.cpp
  src/core/node_detector.cpp
  src/core/node_map.cpp
  src/core/node_model.cpp
  src/core/node_tracker.cpp
  src/core/odometry_fusion.cpp
  src/core/param_file.cpp
  src/core/pipeline.cpp
  src/core/pipeline_types.cpp
  src/core/pose_covariance.cpp
  src/core/pose_estimator.cpp
  src/core/spatial_index.cpp
  src/core/wearer_pose.cpp
)
target_include_directories(${PROJECT_NAME}_core PUBLIC include)  # OpenCV's come with its targets
target_include_directories(${PROJECT_NAME}_core PRIVATE src/core)
target_link_libraries(${PROJECT_NAME}_core PUBLIC ${OpenCV_LIBS} yaml-cpp PkgConfig::DMTX)

# --- zxing-cpp DataMatrix decoder in the core (optional; benchmark_peers compares it with libdmtx) ---
option(GROUND_NODE_LOCALIZATION_WITH_ZXING "Build the zxing-cpp decoder (zxing_decoder.h) into the core when zxing-cpp is found" ON)
target_sources(${PROJECT_NAME}_core PRIVATE src/core/zxing_decoder.cpp)
set(GNL_ZXING_USED OFF)
if(GROUND_NODE_LOCALIZATION_WITH_ZXING)
  # The API used (ReadBarcodes, Result::bytes) is zxing-cpp 1.4 to 2.x (Debian 12: libzxing-dev). Without
  # it (Ubuntu 20.04 has none) the build goes on with libdmtx only, and says so.
  find_package(ZXing 1.4 QUIET)
  if(ZXing_FOUND AND ZXing_VERSION VERSION_LESS 3)
    set(GNL_ZXING_USED ON)
  else()
    message(WARNING "zxing-cpp 1.4 to 2.x not found (libzxing-dev; found: '${ZXing_VERSION}'): building with libdmtx "
                    "only, which names fewer nodes (README). -DGROUND_NODE_LOCALIZATION_WITH_ZXING=OFF silences this.")
  endif()
endif()
if(GNL_ZXING_USED)
  message(STATUS "zxing-cpp ${ZXing_VERSION} found: ZXingCodeDecoder is built")
  target_link_libraries(${PROJECT_NAME}_core PRIVATE ZXing::ZXing)
  target_compile_definitions(${PROJECT_NAME}_core PRIVATE GROUND_NODE_LOCALIZATION_HAVE_ZXING=1)
else()
  message(STATUS "zxing-cpp not used: zxingAvailable() is false, CodeReader decodes with libdmtx")
endif()
# --- end zxing-cpp --------------------------------------------------------------------------------

# --- Simulator: ROS-free renderer of warehouse walks (src/sim/), a library over the core -----------
add_library(${PROJECT_NAME}_sim
  src/sim/datamatrix.cpp
  src/sim/geometry.cpp
  src/sim/renderer.cpp
  src/sim/statistics.cpp
  src/sim/still.cpp
  src/sim/walker.cpp
  src/sim/warehouse.cpp
)
target_link_libraries(${PROJECT_NAME}_sim PUBLIC ${PROJECT_NAME}_core)
set(GNL_SIMULATE ${PROJECT_NAME}_simulate)  # the simulate tool's target (test bags render with it)
add_executable(${GNL_SIMULATE} src/tools/simulate.cpp)
gnl_short_output_name(${GNL_SIMULATE} simulate)
target_include_directories(${GNL_SIMULATE} PRIVATE ${catkin_INCLUDE_DIRS})
target_link_libraries(${GNL_SIMULATE} ${PROJECT_NAME}_sim ${catkin_LIBRARIES})
if(CATKIN_ENABLE_TESTING)
  gnl_add_gtest(test_sim_still test/core/test_sim_still.cpp)
  target_link_libraries(${PROJECT_NAME}_test_sim_still ${PROJECT_NAME}_sim gtest_main)
  gnl_add_gtest(test_sim_walk test/core/test_sim_walk.cpp)
  target_link_libraries(${PROJECT_NAME}_test_sim_walk ${PROJECT_NAME}_sim gtest_main)
  gnl_add_gtest(test_sim_occluders test/core/test_sim_occluders.cpp)
  target_link_libraries(${PROJECT_NAME}_test_sim_occluders ${PROJECT_NAME}_sim gtest_main)
  gnl_add_gtest(test_node_tracker test/core/test_node_tracker.cpp)
  target_link_libraries(${PROJECT_NAME}_test_node_tracker ${PROJECT_NAME}_sim gtest_main)
  gnl_add_gtest(test_joint_pnp test/core/test_joint_pnp.cpp)
  target_link_libraries(${PROJECT_NAME}_test_joint_pnp ${PROJECT_NAME}_sim gtest_main)
  gnl_add_gtest(test_sim_bag test/core/test_sim_bag.cpp)
  target_include_directories(${PROJECT_NAME}_test_sim_bag PRIVATE ${catkin_INCLUDE_DIRS})
  target_link_libraries(${PROJECT_NAME}_test_sim_bag ${PROJECT_NAME}_sim ${catkin_LIBRARIES} yaml-cpp gtest_main)
  target_compile_definitions(${PROJECT_NAME}_test_sim_bag PRIVATE SIMULATE_EXECUTABLE="$<TARGET_FILE:${GNL_SIMULATE}>")
  add_dependencies(${PROJECT_NAME}_test_sim_bag ${GNL_SIMULATE})
endif()

# --- Nodelets: thin ROS layers over the core ----------------------------------------------------
include_directories(include ${catkin_INCLUDE_DIRS})
add_library(${PROJECT_NAME}_nodelets
  src/nodelets/code_reader_nodelet.cpp
  src/nodelets/image_address_probe.cpp
  src/nodelets/keep_out_aggregator_nodelet.cpp
  src/nodelets/node_detector_nodelet.cpp
  src/nodelets/node_map_publisher.cpp
  src/nodelets/nodelet_startup.cpp
  src/nodelets/pose_estimator_nodelet.cpp
  src/nodelets/ros_conversions.cpp
  src/nodelets/stage_diagnostics.cpp
  src/nodelets/stage_params.cpp
  src/nodelets/tf_demultiplexer_nodelet.cpp
)
add_dependencies(${PROJECT_NAME}_nodelets ${PROJECT_NAME}_generate_messages_cpp ${PROJECT_NAME}_gencfg
                 ${catkin_EXPORTED_TARGETS})
target_link_libraries(${PROJECT_NAME}_nodelets ${PROJECT_NAME}_core ${catkin_LIBRARIES} Boost::thread)

# --- Tools (rosrun ground_node_localization TOOL) ------------------------------------------------
add_executable(${PROJECT_NAME}_benchmark_node_map src/tools/benchmark_node_map.cpp)
gnl_short_output_name(${PROJECT_NAME}_benchmark_node_map benchmark_node_map)
target_link_libraries(${PROJECT_NAME}_benchmark_node_map ${PROJECT_NAME}_core)
add_executable(${PROJECT_NAME}_detect_image src/tools/detect_image.cpp)
gnl_short_output_name(${PROJECT_NAME}_detect_image detect_image)
target_link_libraries(${PROJECT_NAME}_detect_image ${PROJECT_NAME}_core)
add_executable(${PROJECT_NAME}_benchmark_pipeline src/tools/benchmark_pipeline.cpp src/tools/tracking_benchmark.cpp)
gnl_short_output_name(${PROJECT_NAME}_benchmark_pipeline benchmark_pipeline)
target_link_libraries(${PROJECT_NAME}_benchmark_pipeline ${PROJECT_NAME}_sim ${PROJECT_NAME}_core)
# benchmark_peers: ratios against peers on the same frames (libdmtx whole frame, zxing-cpp, paper literal)
add_executable(${PROJECT_NAME}_benchmark_peers src/tools/benchmark_peers.cpp)
gnl_short_output_name(${PROJECT_NAME}_benchmark_peers benchmark_peers)
target_link_libraries(${PROJECT_NAME}_benchmark_peers ${PROJECT_NAME}_sim ${PROJECT_NAME}_core PkgConfig::DMTX)
add_executable(${PROJECT_NAME}_benchmark_nodelets src/tools/benchmark_nodelets.cpp)
gnl_short_output_name(${PROJECT_NAME}_benchmark_nodelets benchmark_nodelets)
add_dependencies(${PROJECT_NAME}_benchmark_nodelets ${PROJECT_NAME}_generate_messages_cpp)
target_link_libraries(${PROJECT_NAME}_benchmark_nodelets ${catkin_LIBRARIES})

# --- Install space: everything the README tells users to run, load or include ---------------------
install(TARGETS ${PROJECT_NAME}_core ${PROJECT_NAME}_nodelets ${PROJECT_NAME}_sim
  ARCHIVE DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION}
  LIBRARY DESTINATION ${CATKIN_PACKAGE_LIB_DESTINATION}
  RUNTIME DESTINATION ${CATKIN_GLOBAL_BIN_DESTINATION})
install(TARGETS ${PROJECT_NAME}_benchmark_node_map ${PROJECT_NAME}_benchmark_nodelets ${PROJECT_NAME}_benchmark_peers
        ${PROJECT_NAME}_benchmark_pipeline ${PROJECT_NAME}_detect_image ${PROJECT_NAME}_simulate
  RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
catkin_install_python(PROGRAMS scripts/run_summary DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
install(PROGRAMS scripts/demo_walk DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
install(DIRECTORY include/${PROJECT_NAME}/ DESTINATION ${CATKIN_PACKAGE_INCLUDE_DESTINATION})
install(FILES nodelet_plugins.xml DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})
install(DIRECTORY cfg config launch DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})

# --- Tests ---------------------------------------------------------------------------------------
if(CATKIN_ENABLE_TESTING)
  find_package(rostest REQUIRED)
  find_package(roslaunch REQUIRED)
  # Every launch file parses with its arguments unset; the user-facing ones also with real values.
  # The values are package-relative: the check only parses them (node_map and bag are parameter
  # values there), and catkin names the check's target after them, where an absolute path of a deep
  # workspace makes a file name longer than 255 bytes.
  roslaunch_add_file_check(launch/include IGNORE_UNSET_ARGS)
  roslaunch_add_file_check(launch/manager.launch)
  roslaunch_add_file_check(launch/localization.launch node_map:=test/data/small_nodes.yaml)
  # With bag:= given, demo.launch renders nothing while it is read.
  roslaunch_add_file_check(launch/demo.launch bag:=test/data/demo.bag)
  roslaunch_add_file_check(launch/node_map.launch node_map:=test/data/small_nodes.yaml)

  gnl_add_gtest(test_node_map test/core/test_node_map.cpp)
  target_link_libraries(${PROJECT_NAME}_test_node_map ${PROJECT_NAME}_core gtest_main)
  gnl_add_gtest(test_param_file test/core/test_param_file.cpp)
  target_link_libraries(${PROJECT_NAME}_test_param_file ${PROJECT_NAME}_core gtest_main)

  gnl_add_gtest(test_odometry_fusion test/core/test_odometry_fusion.cpp)
  target_link_libraries(${PROJECT_NAME}_test_odometry_fusion ${PROJECT_NAME}_core gtest_main)
  gnl_add_gtest(test_localizer test/core/test_localizer.cpp)
  target_link_libraries(${PROJECT_NAME}_test_localizer ${PROJECT_NAME}_core gtest_main)
  gnl_add_gtest(test_odometry_wait_queue test/core/test_odometry_wait_queue.cpp)
  target_link_libraries(${PROJECT_NAME}_test_odometry_wait_queue ${PROJECT_NAME}_core gtest_main pthread)
  gnl_add_gtest(test_pose_covariance test/core/test_pose_covariance.cpp)
  target_link_libraries(${PROJECT_NAME}_test_pose_covariance ${PROJECT_NAME}_core gtest_main)
  gnl_add_gtest(test_exposure_estimator test/core/test_exposure_estimator.cpp)
  target_link_libraries(${PROJECT_NAME}_test_exposure_estimator ${PROJECT_NAME}_core gtest_main)

  gnl_add_gtest(test_ros_conversions test/ros/test_ros_conversions.cpp src/nodelets/ros_conversions.cpp)
  add_dependencies(${PROJECT_NAME}_test_ros_conversions ${PROJECT_NAME}_generate_messages_cpp)
  target_link_libraries(${PROJECT_NAME}_test_ros_conversions ${PROJECT_NAME}_core ${catkin_LIBRARIES} gtest_main)

  # The .cfg files agree with the core's parameter structs.
  gnl_add_gtest(test_stage_params test/ros/test_stage_params.cpp src/nodelets/stage_params.cpp)
  add_dependencies(${PROJECT_NAME}_test_stage_params ${PROJECT_NAME}_gencfg)
  target_link_libraries(${PROJECT_NAME}_test_stage_params ${PROJECT_NAME}_core ${catkin_LIBRARIES} gtest_main)
  target_compile_definitions(${PROJECT_NAME}_test_stage_params
                             PRIVATE GNL_DEFAULT_PARAMS_YAML="${PROJECT_SOURCE_DIR}/config/default_params.yaml")

  gnl_add_gtest(test_camera_model test/core/test_camera_model.cpp)
  target_link_libraries(${PROJECT_NAME}_test_camera_model ${PROJECT_NAME}_core gtest_main)
  gnl_add_gtest(test_pipeline test/core/test_pipeline.cpp TIMEOUT 240)
  target_link_libraries(${PROJECT_NAME}_test_pipeline ${PROJECT_NAME}_sim ${PROJECT_NAME}_core gtest_main)
  gnl_add_gtest(test_code_matcher test/core/test_code_matcher.cpp TIMEOUT 240)
  target_link_libraries(${PROJECT_NAME}_test_code_matcher ${PROJECT_NAME}_sim ${PROJECT_NAME}_core gtest_main)
  gnl_add_gtest(test_code_reader_backends test/core/test_code_reader_backends.cpp TIMEOUT 240)
  target_link_libraries(${PROJECT_NAME}_test_code_reader_backends ${PROJECT_NAME}_sim ${PROJECT_NAME}_core gtest_main)

  # A rostest over files of this build (bags, maps): its paths go into a wrapper launch written into the
  # build tree, never into ARGS. catkin names a test after its ARGS, and paths there made target names
  # over 255 bytes in a deep workspace. NAME names the test (short, unique).
  function(add_bag_rostest name test_file)
    cmake_parse_arguments(_bag "" "" "ARGS;DEPENDENCIES" ${ARGN})
    set(_args "")
    foreach(_a ${_bag_ARGS})
      string(FIND "${_a}" ":=" _at)
      string(SUBSTRING "${_a}" 0 ${_at} _key)
      math(EXPR _at "${_at} + 2")
      string(SUBSTRING "${_a}" ${_at} -1 _value)
      string(APPEND _args "    <arg name=\"${_key}\" value=\"${_value}\"/>\n")
    endforeach()
    # Named apart from the source .test files: `rostest PACKAGE FILE` must find one file by its name.
    set(_wrapper ${CMAKE_CURRENT_BINARY_DIR}/rostests/${name}_generated.test)
    file(WRITE ${_wrapper} "<launch>\n  <!-- written by CMakeLists.txt (add_bag_rostest): ${test_file} with this build's files -->\n"
                           "  <include file=\"${CMAKE_CURRENT_SOURCE_DIR}/${test_file}\">\n${_args}  </include>\n</launch>\n")
    add_rostest(${_wrapper} DEPENDENCIES ${_bag_DEPENDENCIES})
  endfunction()

  add_rostest(test/node_map.test)
  add_rostest(test/bad_node_map.test)
  add_rostest(test/bad_input.test)

  # --- Bag rostests: bags rendered by the simulator when the tests are built (fixed seeds, short) ---
  # GNL_TEST_BAG_DIR: bags another tree rendered already (a sanitizer tree uses the main one's; its
  # instrumented simulator would take many minutes to render them again).
  set(GNL_TEST_BAG_DIR "" CACHE PATH "Use the test bags rendered in this folder instead of rendering them")
  set(TEST_BAG_DIR ${CMAKE_CURRENT_BINARY_DIR}/test_bags)
  if(GNL_TEST_BAG_DIR)
    set(TEST_BAG_DIR ${GNL_TEST_BAG_DIR})
  endif()
  set(TEST_BAGS)
  function(add_test_bag name scenario seed duration_s)
    if(GNL_TEST_BAG_DIR)
      return()
    endif()
    add_custom_command(OUTPUT ${TEST_BAG_DIR}/${name}.bag
      COMMAND ${CMAKE_COMMAND} -E make_directory ${TEST_BAG_DIR}
      COMMAND $<TARGET_FILE:${GNL_SIMULATE}> --scenario ${scenario} --seed ${seed} --duration ${duration_s}
              --out ${TEST_BAG_DIR}/${name}.bag --quiet --no-decode-stats ${ARGN}
      DEPENDS ${GNL_SIMULATE}
      COMMENT "Rendering test bag ${name} (${scenario}, seed ${seed}, ${duration_s} s)" VERBATIM)
    set(TEST_BAGS ${TEST_BAGS} ${TEST_BAG_DIR}/${name}.bag PARENT_SCOPE)
  endfunction()
  add_test_bag(standing standing 3 12)
  # Walks whose codes mostly cannot be read, with the spec's odometry drift (issue 6).
  add_test_bag(fast fast 3 20)
  add_test_bag(lowlight lowlight 4 20)
  add_test_bag(mixed mixed 5 30)
  add_test_bag(slow_planted slow 5 40 --plant-misreads 2)
  # Crouching (issue 13): the camera low and tilted, nodes near and oblique; tracking carries it.
  add_test_bag(crouch crouch 6 20)
  # Partial nodes (issue 13): the wearer's shoes and pallets over some nodes (simulate --occluders).
  add_test_bag(partial fast 2 20 --occluders)
  # Several nodes in view (issue 13): a denser node grid (0.5 m) puts two or three in the reference view.
  add_test_bag(dense slow 3 14 --node-spacing 0.5)
  # Another camera (issue 13): 640 x 512 binned at f 1200 px, codes of 7 - 16 px that no decoder reads; no
  # start given, so the first node and the start's confirmation come from codes matched against the map.
  add_test_bag(binned fast 3 20 --width 640 --height 512 --focal 1200)
  add_custom_target(test_bags DEPENDS ${TEST_BAGS})
  add_dependencies(tests test_bags)

  set(GNL_TEST_LOCALIZATION_BAG ${PROJECT_NAME}_test_localization_bag)
  catkin_add_executable_with_gtest(${GNL_TEST_LOCALIZATION_BAG} test/ros/test_localization_bag.cpp EXCLUDE_FROM_ALL)
  gnl_short_output_name(${GNL_TEST_LOCALIZATION_BAG} test_localization_bag)
  add_dependencies(${GNL_TEST_LOCALIZATION_BAG} ${PROJECT_NAME}_gencfg ${PROJECT_NAME}_generate_messages_cpp)
  target_link_libraries(${GNL_TEST_LOCALIZATION_BAG} ${catkin_LIBRARIES})
  # Built with the other tests (in parallel), not by the first rostest that runs it (alone, on one core).
  add_dependencies(tests ${GNL_TEST_LOCALIZATION_BAG})
  add_bag_rostest(localization_bag test/localization_bag.test DEPENDENCIES ${GNL_TEST_LOCALIZATION_BAG} test_bags
    ARGS bag:=${TEST_BAG_DIR}/standing.bag node_map:=${TEST_BAG_DIR}/standing_nodes.yaml)
  # The same walk with the start confirmation the defaults require: one node never confirms, so its poses
  # go out untrusted (publish_unconfirmed_start) with an empty keep_out and no map -> odom.
  add_bag_rostest(unconfirmed_start_bag test/localization_bag.test DEPENDENCIES ${GNL_TEST_LOCALIZATION_BAG} test_bags
    ARGS bag:=${TEST_BAG_DIR}/standing.bag node_map:=${TEST_BAG_DIR}/standing_nodes.yaml
         require_start_confirmation:=true expect_trusted:=false test_name:=unconfirmed_start_bag)
  add_bag_rostest(pose_rate_bag test/pose_rate_bag.test DEPENDENCIES test_bags
    ARGS bag:=${TEST_BAG_DIR}/standing.bag node_map:=${TEST_BAG_DIR}/standing_nodes.yaml)
  add_bag_rostest(fix_rate_bag test/fix_rate_bag.test DEPENDENCIES test_bags
    ARGS bag:=${TEST_BAG_DIR}/standing.bag node_map:=${TEST_BAG_DIR}/standing_nodes.yaml)
  add_bag_rostest(missing_mount_bag test/missing_mount_bag.test DEPENDENCIES test_bags
    ARGS bag:=${TEST_BAG_DIR}/standing.bag node_map:=${TEST_BAG_DIR}/standing_nodes.yaml)
  # Zero-copy: the ImageAddressProbe nodelet in the pipeline's manager compares image buffer addresses.
  add_bag_rostest(zero_copy_bag test/zero_copy_bag.test DEPENDENCIES test_bags
    ARGS bag:=${TEST_BAG_DIR}/standing.bag node_map:=${TEST_BAG_DIR}/standing_nodes.yaml)
  add_bag_rostest(reconfigure_bag test/reconfigure_bag.test DEPENDENCIES ${GNL_TEST_LOCALIZATION_BAG}
    ARGS bag:=${TEST_BAG_DIR}/standing.bag node_map:=${TEST_BAG_DIR}/standing_nodes.yaml)
  # Odometry fusion on drifting walks; the fix-rate goals of issue 6 per scenario, one test each
  # (fusion_bag_SCENARIO).
  # slow_planted: each planted sticker's decoded id contradicts the estimate, which then publishes no pose
  # (keep-out contract rule 4, decoded_disagreement) until another decoded node agrees: about 2.5 s each at
  # walking pace; measured 79.4 %.
  foreach(run fast:0.75 lowlight:0.75 mixed:0.5 slow_planted:0.75 crouch:0.85 partial:0.8 dense:0.85 binned:0.9)
    string(REPLACE ":" ";" parts ${run})
    list(GET parts 0 scenario)
    list(GET parts 1 fix_fraction)
    set(extra_args "")
    if(scenario STREQUAL "slow_planted")
      # map -> odom corrects by 10.6 and 13.0 cm (two fresh-clone runs; live playback timing) at the first fix of
      # node 63316 after 1.9 s without a node, since the simulated odometry reports its tilt with error; tf
      # map -> vest stays within its drift bound throughout (worst 2.2 cm). As for `partial`: 15 cm.
      set(extra_args planted:=true max_correction_step_m:=0.15)
    endif()
    if(scenario STREQUAL "crouch")
      # Measured 0.24 with a stated mount uncertainty of 5 mm / 0.3 deg per axis: close to the node the mount's
      # error dominates, one draw per bag, and this bag's is 5 mm / 0.3 deg in all (2.9 mm / 0.17 deg per
      # axis). The defaults are now 4 mm / 0.25 deg (wearer_pose.h MountUncertainty).
      set(extra_args min_nees:=0.2)
    endif()
    if(scenario STREQUAL "partial")
      # Fixes on frames with 5 to 8 cells of a node visible: goal 0.8 (issue 13), measured 15 / 17 (0.88) live in
      # three runs, max error 1.7 cm, since verification drops codes half under a pallet's board
      # (occluded_cell_asymmetry) and moves a lattice whose solid square lies on another cell, an occluder's
      # edge beside it not competing (solidPlace); 13 / 17 before that, 9 / 17 before both.
      # A partial node's fix turns the heading more than a whole one's (fewer cells): after the 2.1 s gap at
      # 7.5 - 9.7 s map -> odom corrects by 14.1 - 14.2 cm at the next fix (evaluate and live, with the code
      # matcher on and off alike), 15.1 cm once in a live run on a loaded machine; tf map -> vest stays within
      # its drift bound throughout (worst 5.8 cm).
      set(extra_args min_partial_fix_fraction:=0.8 max_correction_step_m:=0.18)
    endif()
    if(scenario STREQUAL "mixed")
      # After the mixed walk's longest gap without a fix (fast walking at 160 lux) map -> odom corrects by
      # 10.1 - 10.2 cm at the next fix (measured, live and in CI, since the predicted blur vector was fixed);
      # tf map -> vest stays within its drift bound throughout (worst 4.4 cm).
      set(extra_args max_correction_step_m:=0.12)
    endif()
    if(scenario STREQUAL "dense")
      # Poses from several nodes: measured 139 / 245 on a 20 s bag of the same walk (seed 3).
      set(extra_args min_joint_fix_fraction:=0.3)
    endif()
    add_bag_rostest(fusion_bag_${scenario} test/fusion_bag.test DEPENDENCIES ${GNL_TEST_LOCALIZATION_BAG} test_bags
      ARGS scenario:=${scenario} min_fix_fraction:=${fix_fraction} ${extra_args} dir:=${TEST_BAG_DIR})
  endforeach()
  add_bag_rostest(keep_out_bag test/keep_out_bag.test DEPENDENCIES ${GNL_TEST_LOCALIZATION_BAG} test_bags
    ARGS bag:=${TEST_BAG_DIR}/fast.bag node_map:=${TEST_BAG_DIR}/fast_nodes.yaml)
  add_bag_rostest(no_odometry_bag test/no_odometry_bag.test DEPENDENCIES ${GNL_TEST_LOCALIZATION_BAG} test_bags
    ARGS bag:=${TEST_BAG_DIR}/standing.bag node_map:=${TEST_BAG_DIR}/standing_nodes.yaml)
  add_bag_rostest(initial_pose_bag test/initial_pose_bag.test DEPENDENCIES ${GNL_TEST_LOCALIZATION_BAG} test_bags
    ARGS bag:=${TEST_BAG_DIR}/fast.bag node_map:=${TEST_BAG_DIR}/fast_nodes.yaml)
  # Load, run and unload the stages 20 times while a bag plays (issue 11); under ASan in the sanitizer runs.
  add_bag_rostest(load_unload_bag test/load_unload_bag.test DEPENDENCIES test_bags
    ARGS bag:=${TEST_BAG_DIR}/fast.bag node_map:=${TEST_BAG_DIR}/fast_nodes.yaml)
endif()

# --- localize_bag and evaluate (issue 7): the nodelets over a bag in one process; scored reports ---
set(GNL_LOCALIZE_BAG ${PROJECT_NAME}_localize_bag)
add_executable(${PROJECT_NAME}_localize_bag src/tools/localize_bag.cpp)
gnl_short_output_name(${PROJECT_NAME}_localize_bag localize_bag)
add_dependencies(${GNL_LOCALIZE_BAG} ${PROJECT_NAME}_generate_messages_cpp ${PROJECT_NAME}_nodelets)
target_link_libraries(${GNL_LOCALIZE_BAG} ${PROJECT_NAME}_core ${PROJECT_NAME}_nodelets ${catkin_LIBRARIES} yaml-cpp)
install(TARGETS ${GNL_LOCALIZE_BAG} RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
catkin_install_python(PROGRAMS scripts/evaluate DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
if(CATKIN_ENABLE_TESTING)
  # rostest: localize_bag under rostest's master on the standing test bag, checked against the truth.
  add_bag_rostest(localize_bag test/localize_bag.test DEPENDENCIES ${GNL_LOCALIZE_BAG} test_bags
    ARGS bag:=${TEST_BAG_DIR}/standing.bag node_map:=${TEST_BAG_DIR}/standing_nodes.yaml)
  # The same checks without rostest: localize_bag starts its own private rosmaster.
  catkin_run_tests_target(localize_bag standalone localize_bag_standalone.xml
    COMMAND "/usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test/ros/test_localize_bag.py --bag ${TEST_BAG_DIR}/standing.bag --node-map ${TEST_BAG_DIR}/standing_nodes.yaml --localize-bag $<TARGET_FILE:${GNL_LOCALIZE_BAG}> --params ${CMAKE_CURRENT_SOURCE_DIR}/test/data/trust_first_decoded_node.yaml --private-master --gtest_output=xml:${CATKIN_TEST_RESULTS_DIR}/${PROJECT_NAME}/localize_bag_standalone.xml"
    DEPENDENCIES ${GNL_LOCALIZE_BAG} test_bags)
endif()
# --- end localize_bag and evaluate ----------------------------------------------------------------

# --- Safety work (issue 11): the fault-injection rostests (test/faults/) and the regression tests of
# the crashes the fuzzers found (test/fuzz/; the fuzzers themselves build in a clang tree of their
# own: scripts/fuzz). GNL_FULL_TESTS=ON (scripts/test --full) adds the fault cases CI leaves out.
option(GNL_FULL_TESTS "Also build and run the long fault-injection and sanitizer rostests" OFF)
if(CATKIN_ENABLE_TESTING)
  include(test/faults/faults.cmake OPTIONAL)
  include(test/fuzz/regressions.cmake OPTIONAL)
endif()

# --- Fleet (issue 12) ---
# Several workers in one ROS graph: the tf demultiplexer and the keep-out aggregator (core classes here,
# nodelets in the nodelets library above), simulate --workers N, the 3-worker bag rostest and
# benchmark_fleet (README "Fleet").
target_sources(${PROJECT_NAME}_core PRIVATE src/core/keep_out_fleet.cpp src/core/tf_router.cpp)
target_sources(${PROJECT_NAME}_sim PRIVATE src/sim/fleet.cpp)
target_sources(${GNL_SIMULATE} PRIVATE src/tools/simulate_fleet.cpp)
catkin_install_python(PROGRAMS scripts/benchmark_fleet DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
if(CATKIN_ENABLE_TESTING)
  gnl_add_gtest(test_keep_out_fleet test/core/test_keep_out_fleet.cpp)
  target_link_libraries(${PROJECT_NAME}_test_keep_out_fleet ${PROJECT_NAME}_core gtest_main)
  gnl_add_gtest(test_tf_router test/core/test_tf_router.cpp)
  target_link_libraries(${PROJECT_NAME}_test_tf_router ${PROJECT_NAME}_core gtest_main)
  gnl_add_gtest(test_sim_fleet test/core/test_sim_fleet.cpp)
  target_link_libraries(${PROJECT_NAME}_test_sim_fleet ${PROJECT_NAME}_sim gtest_main)
  roslaunch_add_file_check(launch/fleet.launch node_map:=test/data/small_nodes.yaml count:=3)

  # The 3-worker bag: rendered in this tree even when GNL_TEST_BAG_DIR names another tree's bags
  # (those hold the single-worker walks only). 10 s of slow walk at 5 Hz, 150 frames in all.
  set(GNL_FLEET_BAG ${CMAKE_CURRENT_BINARY_DIR}/test_bags_fleet/fleet3.bag)
  add_custom_command(OUTPUT ${GNL_FLEET_BAG}
    COMMAND ${CMAKE_COMMAND} -E make_directory ${CMAKE_CURRENT_BINARY_DIR}/test_bags_fleet
    COMMAND $<TARGET_FILE:${GNL_SIMULATE}> --scenario slow --seed 12 --duration 10 --rate 5 --workers 3
            --out ${GNL_FLEET_BAG} --quiet --no-decode-stats
    DEPENDS ${GNL_SIMULATE}
    COMMENT "Rendering test bag fleet3 (3 workers, slow, seed 12, 10 s at 5 Hz)" VERBATIM)
  add_custom_target(${PROJECT_NAME}_fleet_test_bag DEPENDS ${GNL_FLEET_BAG})
  add_dependencies(tests ${PROJECT_NAME}_fleet_test_bag)
  add_bag_rostest(fleet_bag test/fleet_bag.test DEPENDENCIES ${PROJECT_NAME}_fleet_test_bag
    ARGS bag:=${GNL_FLEET_BAG} node_map:=${CMAKE_CURRENT_BINARY_DIR}/test_bags_fleet/fleet3_nodes.yaml)
endif()

# --- Compressed recordings (issue 12) ---
# Every C++ tool parses its arguments with boost::program_options (src/tools/tool_options.h) and writes
# JSON with nlohmann-json. localize_bag reads sensor_msgs/CompressedImage; its checks of the recording
# (compressed_image) are compiled in from the nodelets' conversions (the plugin library is loaded by
# pluginlib, never linked).
foreach(gnl_tool localize_bag detect_image benchmark_node_map benchmark_pipeline benchmark_peers benchmark_nodelets
                 simulate)
  target_link_libraries(${PROJECT_NAME}_${gnl_tool} Boost::program_options nlohmann_json::nlohmann_json)
endforeach()
# ros_conversions and stage_params (the parameter file schema) come with the nodelets library.
if(CATKIN_ENABLE_TESTING)
  # The standing walk again as simulate --compressed writes it (the same seed: the same pixels), PNG and
  # JPEG at quality 95; rendered in this tree even when GNL_TEST_BAG_DIR names another tree's bags.
  set(GNL_COMPRESSED_BAG_DIR ${CMAKE_CURRENT_BINARY_DIR}/test_bags_compressed)
  set(GNL_COMPRESSED_BAGS)
  foreach(variant png:png jpeg95:jpeg:95)
    string(FIND "${variant}" ":" _colon)
    string(SUBSTRING "${variant}" 0 ${_colon} _name)
    math(EXPR _colon "${_colon} + 1")
    string(SUBSTRING "${variant}" ${_colon} -1 _format)
    set(_bag ${GNL_COMPRESSED_BAG_DIR}/standing_${_name}.bag)
    add_custom_command(OUTPUT ${_bag}
      COMMAND ${CMAKE_COMMAND} -E make_directory ${GNL_COMPRESSED_BAG_DIR}
      COMMAND $<TARGET_FILE:${GNL_SIMULATE}> --scenario standing --seed 3 --duration 12 --compressed ${_format}
              --out ${_bag} --quiet --no-decode-stats
      DEPENDS ${GNL_SIMULATE}
      COMMENT "Rendering test bag standing_${_name} (standing, seed 3, 12 s, --compressed ${_format})" VERBATIM)
    list(APPEND GNL_COMPRESSED_BAGS ${_bag})
  endforeach()
  add_custom_target(${PROJECT_NAME}_compressed_test_bags DEPENDS ${GNL_COMPRESSED_BAGS})
  add_dependencies(tests ${PROJECT_NAME}_compressed_test_bags)
  # localize_bag on the raw, PNG and JPEG-95 versions of one walk: PNG gives the raw fixes exactly, JPEG 95
  # keeps at least 95 % of them and none is wrong (> 15 cm or 10 deg off the truth).
  catkin_run_tests_target(compressed_bag standalone compressed_bag_standalone.xml
    COMMAND "/usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test/ros/test_compressed_bag.py --raw ${TEST_BAG_DIR}/standing.bag --png ${GNL_COMPRESSED_BAG_DIR}/standing_png.bag --jpeg ${GNL_COMPRESSED_BAG_DIR}/standing_jpeg95.bag --node-map ${TEST_BAG_DIR}/standing_nodes.yaml --localize-bag $<TARGET_FILE:${GNL_LOCALIZE_BAG}> --params ${CMAKE_CURRENT_SOURCE_DIR}/test/data/trust_first_decoded_node.yaml --min-jpeg-fraction 0.95 --gtest_output=xml:${CATKIN_TEST_RESULTS_DIR}/${PROJECT_NAME}/compressed_bag_standalone.xml"
    DEPENDENCIES ${GNL_LOCALIZE_BAG} ${PROJECT_NAME}_compressed_test_bags test_bags)
  # Live: the production launch with image_transport:=compressed on the PNG bag, the accuracy checks of
  # localization_bag (Debian has no compressed plugin: the NodeDetector's own decoding of /compressed).
  add_bag_rostest(localization_bag_compressed test/localization_bag.test
    DEPENDENCIES ${GNL_TEST_LOCALIZATION_BAG} ${PROJECT_NAME}_compressed_test_bags test_bags
    ARGS bag:=${GNL_COMPRESSED_BAG_DIR}/standing_png.bag node_map:=${TEST_BAG_DIR}/standing_nodes.yaml
         image_transport:=compressed test_name:=localization_bag_compressed_accuracy)
  # localize_bag beside a running roscore of the test's own: that master's parameters and topics stay as
  # they were, with and without --master; bad arguments, a corrupt bag, a full disk and signals end with
  # one line, a non-zero status and no private master left behind.
  catkin_run_tests_target(localize_bag live_master localize_bag_live_master.xml
    COMMAND "/usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/test/ros/test_localize_bag_master.py --bag ${TEST_BAG_DIR}/standing.bag --node-map ${TEST_BAG_DIR}/standing_nodes.yaml --localize-bag $<TARGET_FILE:${GNL_LOCALIZE_BAG}> --gtest_output=xml:${CATKIN_TEST_RESULTS_DIR}/${PROJECT_NAME}/localize_bag_live_master.xml"
    DEPENDENCIES ${GNL_LOCALIZE_BAG} test_bags)
endif()
