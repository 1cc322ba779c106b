// Propagating a pose covariance through fixed transforms (camera in node -> wearer in map).
#pragma once

#include <opencv2/core.hpp>

#include "ground_node_localization/pipeline_types.h"

namespace ground_node_localization {

/// Covariance of X = a * p * b, for a and b exact and p uncertain with covariance `p_covariance`.
///
/// Convention (that of geometry_msgs/PoseWithCovariance): 6 x 6, position (m) then rotation
/// (rad), both perturbations expressed in the parent frame of the pose: t' = t + dt and
/// R' = Exp(dtheta) * R. The result uses the same convention in the parent frame of a.
cv::Matx66d propagateCovariance(const Pose& a, const Pose& p, const cv::Matx66d& p_covariance, const Pose& b);

/// Yaw (radians, about +z of the parent frame) of a rotation: the heading of its x axis.
double yawOf(const cv::Matx33d& rotation);

}  // namespace ground_node_localization
