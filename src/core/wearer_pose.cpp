#include "ground_node_localization/wearer_pose.h"

#include <cmath>

#include "ground_node_localization/pose_covariance.h"

namespace ground_node_localization {

Pose nodeInMap(const GroundNode& node, double floor_height) {
  Pose pose = Pose::rotationZ(node.yaw);
  pose.translation = {node.x, node.y, floor_height};
  return pose;
}

WearerPose wearerPoseInMap(const std::vector<Pose>& camera_in_node, const cv::Matx66d& camera_in_node_covariance,
                           const GroundNode& node, double floor_height, const Pose& camera_in_base,
                           const SurveyUncertainty& survey) {
  WearerPose out;
  const Pose node_pose = nodeInMap(node, floor_height);
  const Pose base_in_camera = camera_in_base.inverse();
  for (const Pose& c : camera_in_node) out.base_in_map.push_back(node_pose * c * base_in_camera);
  out.covariance = cv::Matx66d::zeros();
  if (camera_in_node.empty()) return out;
  out.covariance = propagateCovariance(node_pose, camera_in_node[0], camera_in_node_covariance, base_in_camera);
  // Survey error of the node: a shift (dx, dy) and a turn dyaw about the node origin, which
  // swings the wearer's position by dyaw times the lever arm.
  const cv::Vec3d arm = out.base_in_map[0].translation - node_pose.translation;
  cv::Matx<double, 6, 3> j = cv::Matx<double, 6, 3>::zeros();
  j(0, 0) = 1.0;
  j(1, 1) = 1.0;
  j(0, 2) = -arm[1];
  j(1, 2) = arm[0];
  j(5, 2) = 1.0;
  const cv::Matx33d survey_cov(survey.position_sigma_m * survey.position_sigma_m, 0, 0, 0,
                               survey.position_sigma_m * survey.position_sigma_m, 0, 0, 0,
                               survey.yaw_sigma_rad * survey.yaw_sigma_rad);
  out.covariance += j * survey_cov * j.t();
  return out;
}

}  // namespace ground_node_localization
