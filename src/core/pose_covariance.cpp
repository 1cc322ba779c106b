#include "ground_node_localization/pose_covariance.h"

#include <cmath>

namespace ground_node_localization {

namespace {
cv::Matx33d skew(const cv::Vec3d& v) { return {0, -v[2], v[1], v[2], 0, -v[0], -v[1], v[0], 0}; }
}  // namespace

cv::Matx66d propagateCovariance(const Pose& a, const Pose& p, const cv::Matx66d& p_covariance, const Pose& b) {
  // d(p * b): dt = dt_p - [R_p t_b]x dtheta, dtheta unchanged; then a rotates both.
  const cv::Matx33d lever = -(a.rotation * skew(p.rotation * b.translation));
  cv::Matx66d jacobian = cv::Matx66d::zeros();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) {
      jacobian(r, c) = a.rotation(r, c);
      jacobian(r, c + 3) = lever(r, c);
      jacobian(r + 3, c + 3) = a.rotation(r, c);
    }
  return jacobian * p_covariance * jacobian.t();
}

double yawOf(const cv::Matx33d& rotation) { return std::atan2(rotation(1, 0), rotation(0, 0)); }

}  // namespace ground_node_localization
