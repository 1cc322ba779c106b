#include "ground_node_localization/pipeline_types.h"

#include <algorithm>
#include <cmath>

#include <opencv2/calib3d.hpp>

namespace ground_node_localization {

const char* reasonName(FailureReason reason) {
  switch (reason) {
    case FailureReason::kNone: return "";
    case FailureReason::kBadImage: return "bad_image";
    case FailureReason::kBadCalibration: return "bad_calibration";
    case FailureReason::kNoFeatures: return "no_features";
    case FailureReason::kTooFewFeatures: return "too_few_features";
    case FailureReason::kNodeAtBorder: return "node_at_border";
    case FailureReason::kNoGrid: return "no_grid";
    case FailureReason::kBadGeometry: return "bad_geometry";
  }
  return "unknown";
}

Pose Pose::fromRvecTvec(const cv::Vec3d& rvec, const cv::Vec3d& tvec) {
  Pose pose;
  cv::Rodrigues(rvec, pose.rotation);
  pose.translation = tvec;
  return pose;
}

Pose Pose::rotationZ(double angle_rad) {
  Pose pose;
  const double c = std::cos(angle_rad), s = std::sin(angle_rad);
  pose.rotation = cv::Matx33d(c, -s, 0, s, c, 0, 0, 0, 1);
  return pose;
}

Pose Pose::inverse() const {
  Pose inv;
  inv.rotation = rotation.t();
  inv.translation = -(inv.rotation * translation);
  return inv;
}

Pose Pose::operator*(const Pose& child) const {
  Pose out;
  out.rotation = rotation * child.rotation;
  out.translation = rotation * child.translation + translation;
  return out;
}

cv::Vec4d quaternionFromRotation(const cv::Matx33d& rotation) {
  const cv::Matx33d& m = rotation;
  double qx, qy, qz, qw;
  const double trace = m(0, 0) + m(1, 1) + m(2, 2);
  if (trace > 0) {
    const double s = 0.5 / std::sqrt(trace + 1.0);
    qw = 0.25 / s;
    qx = (m(2, 1) - m(1, 2)) * s;
    qy = (m(0, 2) - m(2, 0)) * s;
    qz = (m(1, 0) - m(0, 1)) * s;
  } else if (m(0, 0) > m(1, 1) && m(0, 0) > m(2, 2)) {
    const double s = 2.0 * std::sqrt(1.0 + m(0, 0) - m(1, 1) - m(2, 2));
    qw = (m(2, 1) - m(1, 2)) / s;
    qx = 0.25 * s;
    qy = (m(0, 1) + m(1, 0)) / s;
    qz = (m(0, 2) + m(2, 0)) / s;
  } else if (m(1, 1) > m(2, 2)) {
    const double s = 2.0 * std::sqrt(1.0 + m(1, 1) - m(0, 0) - m(2, 2));
    qw = (m(0, 2) - m(2, 0)) / s;
    qx = (m(0, 1) + m(1, 0)) / s;
    qy = 0.25 * s;
    qz = (m(1, 2) + m(2, 1)) / s;
  } else {
    const double s = 2.0 * std::sqrt(1.0 + m(2, 2) - m(0, 0) - m(1, 1));
    qw = (m(1, 0) - m(0, 1)) / s;
    qx = (m(0, 2) + m(2, 0)) / s;
    qy = (m(1, 2) + m(2, 1)) / s;
    qz = 0.25 * s;
  }
  const double norm = std::sqrt(qx * qx + qy * qy + qz * qz + qw * qw);
  cv::Vec4d q(qx / norm, qy / norm, qz / norm, qw / norm);
  if (q[3] < 0) q = -q;
  return q;
}

cv::Vec4d Pose::quaternionXyzw() const { return quaternionFromRotation(rotation); }

cv::Matx33d Pose::tilt() const {
  const double yaw = std::atan2(rotation(1, 0), rotation(0, 0));
  return rotationZ(-yaw).rotation * rotation;
}

double Pose::angleTo(const Pose& other) const {
  const cv::Matx33d delta = rotation.t() * other.rotation;
  const double c = std::max(-1.0, std::min(1.0, 0.5 * (delta(0, 0) + delta(1, 1) + delta(2, 2) - 1.0)));
  return std::acos(c);
}

cv::Rect clipToImage(const cv::Rect& rect, const cv::Size& size) {
  if (rect.width <= 0 || rect.height <= 0) return cv::Rect();
  const long long x0 = std::max<long long>(rect.x, 0);
  const long long y0 = std::max<long long>(rect.y, 0);
  const long long x1 = std::min<long long>(static_cast<long long>(rect.x) + rect.width, size.width);
  const long long y1 = std::min<long long>(static_cast<long long>(rect.y) + rect.height, size.height);
  if (x1 <= x0 || y1 <= y0) return cv::Rect();
  return cv::Rect(static_cast<int>(x0), static_cast<int>(y0), static_cast<int>(x1 - x0), static_cast<int>(y1 - y0));
}

}  // namespace ground_node_localization
