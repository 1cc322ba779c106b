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
                           const SurveyUncertainty& survey, const cv::Matx66d& camera_in_node_recurring_covariance) {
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
  const cv::Matx66d survey_part = j * survey_cov * j.t();
  out.covariance += survey_part;
  out.recurring_covariance =
      propagateCovariance(node_pose, camera_in_node[0], camera_in_node_recurring_covariance, base_in_camera) +
      survey_part;
  return out;
}

void addMountUncertainty(const Pose& camera_in_map, const Pose& camera_in_base, const MountUncertainty& mount,
                         cv::Matx66d* covariance) {
  // The true mount is camera_in_base * exp(d), d = (dt, dtheta) in the camera frame. To first order
  // the base moves by R_c (t_bc x dtheta - dt) and turns by -R_c dtheta (map frame), where t_bc is
  // the base origin in the camera frame and R_c the camera's rotation in the map.
  const cv::Matx33d& rc = camera_in_map.rotation;
  const cv::Vec3d q = camera_in_base.inverse().translation;
  const cv::Matx33d skew(0, -q[2], q[1], q[2], 0, -q[0], -q[1], q[0], 0);
  const cv::Matx33d dp_dtheta = rc * skew;
  cv::Matx66d j = cv::Matx66d::zeros();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) {
      j(r, c) = -rc(r, c);
      j(r, c + 3) = dp_dtheta(r, c);
      j(r + 3, c + 3) = -rc(r, c);
    }
  cv::Matx66d m = cv::Matx66d::zeros();
  for (int i = 0; i < 3; ++i) {
    m(i, i) = mount.position_sigma_m * mount.position_sigma_m;
    m(i + 3, i + 3) = mount.rotation_sigma_rad * mount.rotation_sigma_rad;
  }
  *covariance += j * m * j.t();
}

}  // namespace ground_node_localization
