# Fault-injection rostests (issue 11), included from CMakeLists.txt inside if(CATKIN_ENABLE_TESTING).
# A walk is rendered by the simulator at build time (like add_test_bag), inject_fault.py writes a
# faulted copy of it with a sidecar CASE_fault.yaml for each case, and fault.test plays it through
# localization.launch while test_keep_out_contract.py judges the keep-out contract against the
# bag's ground truth. CI (GNL_FULL_TESTS OFF) runs four cases, each well under two minutes;
# scripts/test --full (GNL_FULL_TESTS ON) runs them all. Results: $ROS_HOME/fault_results/CASE.json,
# table: test/faults/summarize.py.
set(FAULT_BAG_DIR ${CMAKE_CURRENT_BINARY_DIR}/fault_bags)
set(FAULT_INJECT ${CMAKE_CURRENT_SOURCE_DIR}/test/faults/inject_fault.py)
set(FAULT_OUTPUTS)

# A walk rendered once for several cases (FAULT_BAG_DIR/NAME.bag, _nodes.yaml, _truth.csv).
function(add_fault_walk name scenario seed duration_s)
  add_custom_command(OUTPUT ${FAULT_BAG_DIR}/${name}.bag
    COMMAND ${CMAKE_COMMAND} -E make_directory ${FAULT_BAG_DIR}
    COMMAND $<TARGET_FILE:${GNL_SIMULATE}> --scenario ${scenario} --seed ${seed} --duration ${duration_s}
            --out ${FAULT_BAG_DIR}/${name}.bag --quiet --no-decode-stats ${ARGN}
    DEPENDS ${GNL_SIMULATE}
    COMMENT "Rendering fault walk ${name} (${scenario}, seed ${seed}, ${duration_s} s)" VERBATIM)
endfunction()

# One case: the faulted bag (or a link to the walk when the judge injects the fault) and its
# sidecar, and its rostest (add_bag_rostest: the paths go into a wrapper launch, the test is named
# fault_CASE).
function(add_fault_case name walk)
  add_custom_command(OUTPUT ${FAULT_BAG_DIR}/${name}_fault.yaml
    COMMAND /usr/bin/python3 ${FAULT_INJECT} --case ${name} --in ${FAULT_BAG_DIR}/${walk}.bag
            --out ${FAULT_BAG_DIR}/${name}.bag
    DEPENDS ${FAULT_BAG_DIR}/${walk}.bag ${FAULT_INJECT}
    COMMENT "Injecting fault ${name} into ${walk}.bag" VERBATIM)
  set(FAULT_OUTPUTS ${FAULT_OUTPUTS} ${FAULT_BAG_DIR}/${name}_fault.yaml PARENT_SCOPE)
  add_bag_rostest(fault_${name} test/faults/fault.test DEPENDENCIES fault_bags ARGS case:=${name} dir:=${FAULT_BAG_DIR})
endfunction()

# The slow walk (seed 5): a decoded node every 2 s or so over its 40 s (99 decoded fixes on 600
# frames with the current pipeline), so every fault is followed by decodable nodes.
add_fault_walk(walk slow 5 40)
add_fault_case(odom_freeze walk)
add_fault_case(malformed_frames walk)
add_fault_case(odom_jump walk)
# The binned camera (the fusion_bag_binned walk): its codes never decode, so after the odometry's
# silence only the code matcher restarts the estimate; no frame inside it may pair with odometry tf
# interpolated across it (Localizer::process).
add_fault_walk(walk_binned fast 3 20 --width 640 --height 512 --focal 1200)
add_fault_case(odom_freeze_binned walk_binned)
if(GNL_FULL_TESTS)
  add_fault_case(baseline walk)
  add_fault_case(odom_reset walk)
  add_fault_case(odom_lag walk)
  add_fault_case(camera_clock walk)
  add_fault_case(tf_static_late walk)
  add_fault_case(bag_loop walk)
  add_fault_case(manager_respawn walk)
  add_fault_case(bad_camera_info walk)
  add_fault_case(bad_initialpose walk)
  add_fault_case(refused_reconfigure walk)
  # The camera stops for 30 s: a longer walk of the same kind, with 25 s after the stop.
  add_fault_walk(walk_long slow 5 75)
  add_fault_case(camera_stop walk_long)
  # Planted stickers (simulate --plant-offset, --plant-start): a wrong relocation that two planted
  # stickers agree on, and a wrong start.
  add_fault_walk(walk_planted_offset slow 5 40 --plant-misreads 2 --plant-offset 2.4,0)
  add_fault_case(planted_offset walk_planted_offset)
  add_fault_walk(walk_planted_start slow 5 40 --plant-start)
  add_fault_case(planted_start walk_planted_start)
endif()
add_custom_target(fault_bags DEPENDS ${FAULT_OUTPUTS})
add_dependencies(tests fault_bags)
