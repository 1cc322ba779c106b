// Helpers shared by the gtests that run the core pipeline on the simulator's stills.
#pragma once

#include <algorithm>
#include <cstdint>

#include "ground_node_localization/camera_model.h"
#include "ground_node_localization/node_map.h"
#include "ground_node_localization/pose_estimator.h"
#include "ground_node_localization/sim/still.h"

namespace ground_node_localization {
namespace still_test {

constexpr double kDeg = M_PI / 180.0;
constexpr long long kNodeId = 12345;  ///< the rendered node

inline CameraModel cameraOf(const sim::CameraIntrinsics& c) { return CameraModel(sim::toCalibration(c)); }

/// The rendered node plus two others, so that ids of other nodes are "in the map".
inline NodeMap mapWith(const sim::StillRequest& request) {
  return NodeMap("map", 0.0, request.model,
                 {request.node_in_map, GroundNode{777, 5.0, 0.0, 0.0}, GroundNode{4242, 0.0, 5.0, 1.0}});
}

/// A still of node kNodeId at the map origin seen from `distance_m`, `tilt_deg` below horizontal.
inline sim::StillRequest viewRequest(double distance_m, double azimuth_rad, std::uint64_t seed,
                                     double tilt_deg = 50.0) {
  sim::StillRequest request;
  request.node_in_map = GroundNode{kNodeId, 0.0, 0.0, 0.0};
  request.camera_in_node = sim::cameraViewingNode(distance_m, tilt_deg * kDeg, azimuth_rad, 0.02);
  request.seed = seed;
  return request;
}

/// Largest distance, pixels, between the estimated cell centres and the rendered ones.
inline double maxPointError(const PoseResult& pose, const sim::StillTruth& truth) {
  double worst = 0;
  for (int c = 0; c < 9; ++c)
    worst = std::max(worst, cv::norm(cv::Vec2d(pose.image_points[c].x, pose.image_points[c].y) - truth.cell_centres[c]));
  return worst;
}

}  // namespace still_test
}  // namespace ground_node_localization
