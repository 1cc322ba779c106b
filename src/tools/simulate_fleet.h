// simulate --workers N: N workers' walks through one warehouse in one bag (simulate's bag mode for a
// fleet). Each worker follows interface.md's bag layout inside its namespace, with its frames
// prefixed: /worker_01/camera/image_raw and camera_info (frame worker_01/down_camera_optical),
// /worker_01/vo/odom, /worker_01/ground_truth/pose (vest in map), on the shared /tf
// worker_01/odom -> worker_01/vest and on /tf_static (one latched message, every worker's mount)
// worker_01/vest -> worker_01/down_camera_optical. Beside the bag: FILE_nodes.yaml (the one
// surveyed map) and FILE_worker_01_truth.csv per worker (interface.md's truth csv).
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "ground_node_localization/sim/fleet.h"
#include "ground_node_localization/sim/renderer.h"
#include "ground_node_localization/sim/walker.h"

namespace ground_node_localization {

struct FleetBagRequest {
  std::string out_path;  ///< FILE.bag
  std::uint64_t seed = 1;
  double duration_s = 30, rate_hz = 15;
  sim::Scenario scenario;               ///< with the run's light overrides
  const sim::Warehouse* warehouse = nullptr;
  sim::CameraIntrinsics optics;         ///< the true optics (every device alike)
  sim::CalibrationError calibration;    ///< each device's camera_info off by this (its own directions)
  double mount_error_m = 0.005, mount_error_rad = 0.3 * M_PI / 180.0;
  sim::OdometryOptions odometry;
  sim::FleetOptions fleet;
  bool quiet = false;
  /// Renders one exposure (simulate's renderCounted: it keeps the run's timing statistics).
  std::function<sim::RenderedFrame(const sim::ExposurePath&, std::uint64_t frame_seed)> render;
  /// Called after each frame with the nodes wholly in view (simulate's statistics line).
  std::function<void(const sim::RenderedFrame&, const std::vector<sim::NodeInView>& whole)> frame_done;
};

/// Writes the bag and its files; throws std::runtime_error naming what could not be written.
void writeFleetBag(const FleetBagRequest& request);

}  // namespace ground_node_localization
