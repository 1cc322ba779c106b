#!/usr/bin/env bash
# Install-space smoke test (issue 12): the package as a warehouse stack deploys it, an install
# space at a path of 200 characters or more, used with nothing of the source or devel space in the
# environment. Writes JUnit XML (one test case per check) to RESULTS_XML.
#
#   smoke_test.sh --from-tree BUILD RESULTS_XML     install an existing build tree (make install into
#                                                  a deep prefix; CI: no second compile)
#   smoke_test.sh --catkin-make RESULTS_XML        a fresh catkin workspace at a deep path with another
#                                                  package beside ours: catkin_make, catkin_make install
#   smoke_test.sh --catkin-build RESULTS_XML       the same workspace through catkin build (catkin_tools,
#                                                  from PyPI into a venv)
#
# Then, from the install space alone: rospack finds the installed share folder; `rospack plugins`
# lists only files that exist; rosrun simulate (a short walk and stills), detect_image on a still,
# localize_bag on the walk, evaluate on its output; roslaunch localization.launch with the walk
# played into it and its poses checked against the truth.
set -uo pipefail
export PATH=/usr/bin:/bin:/usr/sbin:/sbin:$PATH   # Debian's python3 (rospy, catkin)
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
mode=${1:-}; shift || true
case "$mode" in
  --from-tree) tree=$(cd "$1" && pwd); xml=$2 ;;
  --catkin-make|--catkin-build) xml=$1 ;;
  *) sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'; exit 2 ;;
esac
jobs=${GNL_BUILD_JOBS:-$(nproc)}

# A deep workspace: 200+ characters before src/, as users' home directories give.
base=$(mktemp -d /tmp/gnl_install_smoke.XXXXXX)
ws=$base/home/warehouse_robotics/deployments/site_042_north_hall/ros1_workspaces/localization_stack_release_2026_12
ws=$ws/catkin_ws_ground_node_localization_install_smoke_test_with_a_long_name
log=$base/smoke.log
cases=()   # "name|ok|message"
record() { cases+=("$1|$2|$3"); echo "smoke: $1: $([ "$2" = 1 ] && echo ok || echo FAILED) $3"; }
write_xml() {
  local failures=0 c
  for c in "${cases[@]}"; do [ "$(echo "$c" | cut -d'|' -f2)" = 1 ] || failures=$((failures + 1)); done
  {
    echo "<?xml version=\"1.0\"?>"
    echo "<testsuite name=\"install_smoke\" tests=\"${#cases[@]}\" failures=\"$failures\" errors=\"0\">"
    for c in "${cases[@]}"; do
      local name ok message
      name=$(echo "$c" | cut -d'|' -f1); ok=$(echo "$c" | cut -d'|' -f2)
      message=$(echo "$c" | cut -d'|' -f3- | sed 's/&/\&amp;/g; s/</\&lt;/g; s/>/\&gt;/g; s/"/\&quot;/g')
      if [ "$ok" = 1 ]; then echo "  <testcase classname=\"install_smoke\" name=\"$name\"/>"
      else echo "  <testcase classname=\"install_smoke\" name=\"$name\"><failure message=\"$message\"/></testcase>"; fi
    done
    echo "</testsuite>"
  } > "$xml"
  [ "$failures" = 0 ]
}
finish() { write_xml; local rc=$?; [ $rc = 0 ] && rm -rf "$base"; exit $rc; }

mkdir -p "$ws/src"
echo "smoke: workspace $ws (${#ws} characters)"
[ ${#ws} -ge 200 ] || { record workspace_path_length 0 "only ${#ws} characters"; finish; }

if [ "$mode" = --from-tree ]; then
  install_space=$ws/install
  if cmake -DCMAKE_INSTALL_PREFIX="$install_space" "$tree" >"$log" 2>&1 &&
     cmake --build "$tree" --target install -- -j"$jobs" >>"$log" 2>&1; then
    record install_from_tree 1 ""
  else
    record install_from_tree 0 "make install failed: $(tail -n 3 "$log" | tr '\n' ' ')"; finish
  fi
else
  # Our package (its tracked files, not the build trees) beside another package whose targets are
  # named like ours would be without the prefix (simulate, test_node_map): no clash.
  (cd "$root" && git ls-files -z | tar --null -T - -cf - | (mkdir -p "$ws/src/ground_node_localization" && cd "$ws/src/ground_node_localization" && tar -xf -))
  other=$ws/src/warehouse_site_tools
  mkdir -p "$other/src"
  cat > "$other/package.xml" <<'EOF'
<?xml version="1.0"?>
<package format="3">
  <name>warehouse_site_tools</name>
  <version>0.0.1</version>
  <description>A neighbour package for the install smoke test: its targets are named like ours unprefixed.</description>
  <maintainer email="site@example.invalid">site</maintainer>
  <license>BSD-3-Clause</license>
  <buildtool_depend>catkin</buildtool_depend>
</package>
EOF
  cat > "$other/CMakeLists.txt" <<'EOF'
cmake_minimum_required(VERSION 3.16)
project(warehouse_site_tools)
find_package(catkin REQUIRED)
catkin_package()
add_executable(simulate src/main.cpp)
add_executable(detect_image src/main.cpp)
add_executable(test_node_map src/main.cpp)
install(TARGETS simulate RUNTIME DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
EOF
  echo 'int main() { return 0; }' > "$other/src/main.cpp"
  if [ "$mode" = --catkin-make ]; then
    install_space=$ws/install
    if (cd "$ws" && catkin_make -DCMAKE_BUILD_TYPE=Release -DPYTHON_EXECUTABLE=/usr/bin/python3 -j"$jobs" >"$log" 2>&1); then
      record catkin_make 1 ""
    else
      record catkin_make 0 "$(grep -m3 -i 'error' "$log" | tr '\n' ' ')"; finish
    fi
    if (cd "$ws" && catkin_make install -DCMAKE_BUILD_TYPE=Release -DPYTHON_EXECUTABLE=/usr/bin/python3 -j"$jobs" >>"$log" 2>&1); then
      record catkin_make_install 1 ""
    else
      record catkin_make_install 0 "$(grep -m3 -i 'error' "$log" | tr '\n' ' ')"; finish
    fi
  else
    venv=$base/venv
    if ! { /usr/bin/python3 -m venv --system-site-packages "$venv" && "$venv/bin/pip" install -q --retries 1 --timeout 30 catkin_tools; } >"$log" 2>&1; then
      record catkin_tools_install 0 "pip install catkin_tools failed: $(tail -n 2 "$log" | tr '\n' ' ')"; finish
    fi
    install_space=$ws/install
    # catkin's CMake must use Debian's python3 (em, genmsg), not the venv's.
    if (cd "$ws" && "$venv/bin/catkin" init >>"$log" 2>&1 &&
        "$venv/bin/catkin" config --install --cmake-args -DCMAKE_BUILD_TYPE=Release -DPYTHON_EXECUTABLE=/usr/bin/python3 >>"$log" 2>&1 &&
        "$venv/bin/catkin" build --no-status --no-notify -j"$jobs" >>"$log" 2>&1); then
      record catkin_build 1 ""
    else
      record catkin_build 0 "$(grep -m3 -i 'error' "$log" | tr '\n' ' ')"; finish
    fi
  fi
fi

# ---- From here on only the install space: a clean environment, nothing of the source or devel space.
data=$base/data
mkdir -p "$data"
in_install() {  # runs "$@" with only the install space sourced (10 minutes at most: a hang fails the check)
  timeout --kill-after=10 600 env -i HOME="$HOME" PATH=/usr/bin:/bin:/usr/sbin:/sbin LANG=C.UTF-8 ROS_HOME="$base/ros_home" \
      GNL_INSTALL="$install_space" GNL_DATA="$data" \
      bash -c 'source "$GNL_INSTALL/setup.bash" && '"$*"
}

share=$(in_install 'rospack find ground_node_localization' 2>>"$log")
if [ "$share" = "$install_space/share/ground_node_localization" ]; then record rospack_find 1 ""
else record rospack_find 0 "rospack finds '$share', not the install space's share folder"; fi

missing=$(in_install 'rospack plugins --attrib=plugin nodelet' 2>>"$log" | awk '{print $2}' | while read -r f; do
  [ -f "$f" ] || echo "$f"; done)
ours=$(in_install 'rospack plugins --attrib=plugin nodelet' 2>>"$log" | grep -c '^ground_node_localization ')
if [ -z "$missing" ] && [ "$ours" = 1 ]; then record rospack_plugins 1 ""
else record rospack_plugins 0 "missing plugin files: ${missing:-none}; our entries: $ours"; fi

if in_install 'rosrun ground_node_localization simulate --scenario standing --seed 3 --duration 6 --out "$GNL_DATA/walk.bag" --quiet && rosrun ground_node_localization simulate --scenario slow --seed 3 --stills "$GNL_DATA/stills" --count 2' >>"$log" 2>&1 \
   && [ -s "$data/walk.bag" ] && [ -s "$data/walk_nodes.yaml" ]; then record rosrun_simulate 1 ""
else record rosrun_simulate 0 "simulate did not write the walk and stills (see $log)"; finish; fi

still=$(ls "$data"/stills/*.png 2>/dev/null | head -n 1)
out=$(in_install "rosrun ground_node_localization detect_image --camera \"\$GNL_DATA/stills/camera.yaml\" --node-map \"\$GNL_DATA/stills/nodes.yaml\" \"$still\"" 2>>"$log")
if echo "$out" | grep -q '"image"'; then record rosrun_detect_image 1 ""
else record rosrun_detect_image 0 "no JSON line from detect_image: $(echo "$out" | head -c 200)"; fi

# The standing walk sees one node all along: nothing could confirm the start (README, keep-out contract).
printf 'pose_estimator:\n  require_start_confirmation: false\n' > "$data/trust.yaml"
if in_install 'rosrun ground_node_localization localize_bag --node-map "$GNL_DATA/walk_nodes.yaml" --params "$GNL_DATA/trust.yaml" --out "$GNL_DATA/walk_localized.bag" --quiet "$GNL_DATA/walk.bag"' >>"$log" 2>&1 \
   && [ -s "$data/walk_localized.bag" ]; then record rosrun_localize_bag 1 ""
else record rosrun_localize_bag 0 "localize_bag failed (see $log)"; fi

if in_install 'rosrun ground_node_localization evaluate "$GNL_DATA/walk.bag" --localized "$GNL_DATA/walk_localized.bag" --report "$GNL_DATA/report"' >>"$log" 2>&1 \
   && ls "$data"/report/*.md >/dev/null 2>&1; then record rosrun_evaluate 1 ""
else record rosrun_evaluate 0 "evaluate wrote no report (see $log)"; fi

# roslaunch on a master of its own (a free port), the walk played into it, the poses judged; the
# installed default parameters with the start trusted (as above).
in_install '/usr/bin/python3 -c "import sys, yaml; p = yaml.safe_load(open(sys.argv[1])); p[\"pose_estimator\"][\"require_start_confirmation\"] = False; yaml.safe_dump(p, open(sys.argv[2], \"w\"))" "$(rospack find ground_node_localization)/config/default_params.yaml" "$GNL_DATA/params.yaml"' 2>>"$log"
port=$(/usr/bin/python3 -c 'import socket; s = socket.socket(); s.bind(("", 0)); print(s.getsockname()[1])')
check=$(cd "$root" && pwd)/test/install/check_live_poses.py
cp "$check" "$data/check_live_poses.py"
if in_install "export ROS_MASTER_URI=http://localhost:$port; roscore -p $port >\"\$GNL_DATA/roscore.log\" 2>&1 & core=\$!;
    trap 'kill \$launch \$play \$core 2>/dev/null; wait 2>/dev/null' EXIT;
    for i in \$(seq 50); do rosparam list >/dev/null 2>&1 && break; sleep 0.2; done;
    rosparam set /use_sim_time true;
    roslaunch ground_node_localization localization.launch node_map:=\"\$GNL_DATA/walk_nodes.yaml\" params:=\"\$GNL_DATA/params.yaml\" >\"\$GNL_DATA/launch.log\" 2>&1 & launch=\$!;
    rosbag play --clock --wait-for-subscribers --quiet -d 2 \"\$GNL_DATA/walk.bag\" --topics /camera/image_raw /camera/camera_info /tf /tf_static /ground_truth/pose >/dev/null 2>&1 & play=\$!;
    python3 \"\$GNL_DATA/check_live_poses.py\" --min-poses 20 --max-error-m 0.15 --timeout 120" \
    > "$data/check.log" 2>>"$log" < /dev/null; then
  record roslaunch_localization 1 "$(tail -n 1 "$data/check.log")"
else
  record roslaunch_localization 0 "$(tail -n 1 "$data/check.log") (see $data/launch.log)"
fi
finish
