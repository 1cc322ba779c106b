#include "ground_node_localization/sim/geometry.h"

#include "ground_node_localization/pipeline_types.h"

#include <cmath>
#include <random>

namespace ground_node_localization {
namespace sim {

ground_node_localization::Pose toCorePose(const Pose& pose) {
  ground_node_localization::Pose out;
  out.rotation = pose.R;
  out.translation = pose.t;
  return out;
}

CameraCalibration toCalibration(const CameraIntrinsics& c) {
  CameraCalibration k;
  k.width = c.width;
  k.height = c.height;
  k.distortion_model = "plumb_bob";
  k.D.assign(c.distortion.begin(), c.distortion.end());
  k.K = {c.fx, 0, c.cx, 0, c.fy, c.cy, 0, 0, 1};
  k.P = {c.fx, 0, c.cx, 0, 0, c.fy, c.cy, 0, 0, 0, 1, 0};
  return k;
}

Pose Pose::inverse() const {
  Pose inv;
  inv.R = R.t();
  inv.t = -(inv.R * t);
  return inv;
}

Pose Pose::operator*(const Pose& other) const {
  Pose out;
  out.R = R * other.R;
  out.t = R * other.t + t;
  return out;
}

std::array<double, 4> Pose::quaternion() const {
  const cv::Vec4d q = quaternionFromRotation(R);
  return {q[0], q[1], q[2], q[3]};
}

Pose Pose::fromQuaternion(const cv::Vec3d& t, double x, double y, double z, double w) {
  const double n = std::sqrt(x * x + y * y + z * z + w * w);
  x /= n, y /= n, z /= n, w /= n;
  Pose p;
  p.t = t;
  p.R = cv::Matx33d(1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),  //
                    2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),  //
                    2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y));
  return p;
}

Pose Pose::fromXyzRpy(double x, double y, double z, double roll, double pitch, double yaw) {
  const double cr = std::cos(roll), sr = std::sin(roll);
  const double cp = std::cos(pitch), sp = std::sin(pitch);
  const double cy = std::cos(yaw), sy = std::sin(yaw);
  const cv::Matx33d rz(cy, -sy, 0, sy, cy, 0, 0, 0, 1);
  const cv::Matx33d ry(cp, 0, sp, 0, 1, 0, -sp, 0, cp);
  const cv::Matx33d rx(1, 0, 0, 0, cr, -sr, 0, sr, cr);
  Pose p;
  p.R = rz * ry * rx;
  p.t = cv::Vec3d(x, y, z);
  return p;
}

cv::Matx33d Pose::axisAngle(const cv::Vec3d& axis, double angle) {
  const cv::Vec3d k = cv::normalize(axis);
  const cv::Matx33d skew(0, -k[2], k[1], k[2], 0, -k[0], -k[1], k[0], 0);
  return cv::Matx33d::eye() + std::sin(angle) * skew + (1 - std::cos(angle)) * (skew * skew);
}

double Pose::yaw() const { return std::atan2(R(1, 0), R(0, 0)); }

double rotationAngle(const cv::Matx33d& a, const cv::Matx33d& b) {
  const cv::Matx33d d = a.t() * b;
  const double c = std::max(-1.0, std::min(1.0, 0.5 * (d(0, 0) + d(1, 1) + d(2, 2) - 1.0)));
  return std::acos(c);
}

CameraIntrinsics CameraIntrinsics::referenceDevice(int width, int height, double focal_px) {
  CameraIntrinsics c;
  c.width = width;
  c.height = height;
  c.fx = focal_px;
  c.fy = focal_px * 1.0004;  // square pixels are never exactly square after calibration
  c.cx = 0.5 * (width - 1) + 3.2 * width / 1280.0;
  c.cy = 0.5 * (height - 1) - 2.1 * height / 1024.0;
  return c;
}

cv::Vec2d CameraIntrinsics::distortNormalized(const cv::Vec2d& xy) const {
  const double x = xy[0], y = xy[1];
  const double k1 = distortion[0], k2 = distortion[1], p1 = distortion[2], p2 = distortion[3], k3 = distortion[4];
  const double r2 = x * x + y * y;
  const double radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));
  return {x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y};
}

cv::Vec2d CameraIntrinsics::undistortNormalized(const cv::Vec2d& xd) const {
  cv::Vec2d x = xd;
  for (int iteration = 0; iteration < 30; ++iteration) {
    const cv::Vec2d error = distortNormalized(x) - xd;
    x -= error;
    if (error[0] * error[0] + error[1] * error[1] < 1e-24) break;
  }
  return x;
}

bool CameraIntrinsics::project(const cv::Vec3d& p, cv::Vec2d* pixel) const {
  if (p[2] <= 1e-9) return false;
  const cv::Vec2d d = distortNormalized({p[0] / p[2], p[1] / p[2]});
  *pixel = {fx * d[0] + cx, fy * d[1] + cy};
  return true;
}

cv::Vec3d CameraIntrinsics::ray(const cv::Vec2d& pixel) const {
  const cv::Vec2d n = undistortNormalized({(pixel[0] - cx) / fx, (pixel[1] - cy) / fy});
  return {n[0], n[1], 1.0};
}

std::uint64_t mixSeed(std::uint64_t seed, std::uint64_t a, std::uint64_t b, std::uint64_t c) {
  auto splitmix = [](std::uint64_t z) {
    z += 0x9e3779b97f4a7c15ULL;
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
    return z ^ (z >> 31);
  };
  return splitmix(splitmix(splitmix(splitmix(seed) ^ a) ^ b) ^ c);
}

namespace {
double randomSign(std::mt19937_64& rng) { return (rng() & 1) ? 1.0 : -1.0; }

cv::Vec3d randomUnitVector(std::mt19937_64& rng) {
  std::normal_distribution<double> normal(0.0, 1.0);
  cv::Vec3d v;
  do v = cv::Vec3d(normal(rng), normal(rng), normal(rng));
  while (cv::norm(v) < 1e-6);
  return cv::normalize(v);
}
}  // namespace

CameraIntrinsics perturbCalibration(const CameraIntrinsics& truth, const CalibrationError& error, std::uint64_t seed) {
  std::mt19937_64 rng(mixSeed(seed, 0xca11b));
  std::uniform_real_distribution<double> angle(0.0, 2 * M_PI);
  CameraIntrinsics cal = truth;
  cal.fx = truth.fx * (1 + randomSign(rng) * error.focal_relative);
  cal.fy = truth.fy * (1 + randomSign(rng) * error.focal_relative);
  const double direction = angle(rng);
  cal.cx = truth.cx + error.principal_point_px * std::cos(direction);
  cal.cy = truth.cy + error.principal_point_px * std::sin(direction);
  cal.distortion[0] = truth.distortion[0] + randomSign(rng) * error.distortion;
  cal.distortion[1] = truth.distortion[1] + randomSign(rng) * error.distortion;
  return cal;
}

Pose perturbPose(const Pose& truth, double translation_m, double rotation_rad, std::uint64_t seed) {
  std::mt19937_64 rng(mixSeed(seed, 0x90a7));
  Pose out = truth;
  out.t = truth.t + randomUnitVector(rng) * translation_m;
  if (rotation_rad != 0) out.R = truth.R * Pose::axisAngle(randomUnitVector(rng), rotation_rad);
  return out;
}

}  // namespace sim
}  // namespace ground_node_localization
