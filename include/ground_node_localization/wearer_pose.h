// From the camera's pose against a node to the wearer's (base frame's) pose in the warehouse.
#pragma once

#include <vector>

#include <opencv2/core.hpp>

#include "ground_node_localization/node_map.h"
#include "ground_node_localization/pipeline_types.h"

namespace ground_node_localization {

/// How well the node map's positions are known (ground-node.md: about 2 mm and 0.2 degrees).
struct SurveyUncertainty {
  double position_sigma_m = 0.002;
  double yaw_sigma_rad = 0.2 * M_PI / 180.0;
};

/// Pose of a node's frame in the map: origin on the floor (z = floor_height), +x along yaw.
Pose nodeInMap(const GroundNode& node, double floor_height);

struct WearerPose {
  std::vector<Pose> base_in_map;  ///< one per camera candidate, same order
  cv::Matx66d covariance;         ///< of base_in_map[0]; ROS order (x y z, then rotation about map x y z)
  /// The part of `covariance` that recurs on every fix of this node with this camera and mount (the
  /// calibration's, the survey's and, once added, the mount's), which fusing fixes cannot average
  /// out; a summand of `covariance`.
  cv::Matx66d recurring_covariance = cv::Matx66d::zeros();
};

/// base_in_map[k] = node_in_map * camera_in_node[k] * camera_in_base^-1. The covariance combines
/// the PnP covariance of camera_in_node[0] (node-frame convention of PoseResult::covariance) with
/// the survey uncertainty of the node (position in x, y and yaw about the node origin, whose lever
/// arm moves the wearer).
/// `camera_in_node_recurring_covariance`: the part of camera_in_node_covariance that recurs from fix to
/// fix (the calibration's), which goes into recurring_covariance with the survey's.
WearerPose wearerPoseInMap(const std::vector<Pose>& camera_in_node, const cv::Matx66d& camera_in_node_covariance,
                           const GroundNode& node, double floor_height, const Pose& camera_in_base,
                           const SurveyUncertainty& survey,
                           const cv::Matx66d& camera_in_node_recurring_covariance = cv::Matx66d::zeros());

/// How well the mount (base -> camera) is calibrated: a sigma per axis. ground-node.md says the mount is
/// off by about 5 mm and 0.3 degrees. Read as the error's size in all, that is 2.9 mm and 0.17 degrees per
/// axis; read per axis, 5 mm and 0.3 degrees. The defaults, 4 mm and 0.25 degrees, lie between the two
/// readings, so the published covariance stays honest (NEES/2 0.5 - 2) under either.
struct MountUncertainty {
  double position_sigma_m = 0.004;
  double rotation_sigma_rad = 0.25 * M_PI / 180.0;
};

/// Adds the mount's calibration uncertainty to `covariance`, the covariance (ROS order, map frame)
/// of base_in_map = camera_in_map * camera_in_base^-1: a mount error moves the wearer by its
/// translation and by its rotation times the lever arm from the camera to the base.
void addMountUncertainty(const Pose& camera_in_map, const Pose& camera_in_base, const MountUncertainty& mount,
                         cv::Matx66d* covariance);

}  // namespace ground_node_localization
