// Rigid poses and the simulator's own pinhole + plumb_bob camera (ROS-free).
//
// The simulator deliberately does not use the pipeline's camera model: its projection is the
// "true optics" of the simulated world, written independently so that a bug in one does not
// hide a bug in the other.
#pragma once

#include <array>
#include <cstdint>
#include <string>

#include <opencv2/core.hpp>

#include "ground_node_localization/camera_model.h"

namespace ground_node_localization {
namespace sim {

/// Rigid transform T_a_b: maps a point given in frame b into frame a (p_a = R * p_b + t).
struct Pose {
  cv::Matx33d R = cv::Matx33d::eye();
  cv::Vec3d t = cv::Vec3d(0, 0, 0);

  cv::Vec3d apply(const cv::Vec3d& p) const { return R * p + t; }
  Pose inverse() const;
  Pose operator*(const Pose& other) const;

  /// Quaternion (x, y, z, w) of R, w >= 0.
  std::array<double, 4> quaternion() const;
  static Pose fromQuaternion(const cv::Vec3d& t, double qx, double qy, double qz, double qw);
  /// R = Rz(yaw) * Ry(pitch) * Rx(roll), radians.
  static Pose fromXyzRpy(double x, double y, double z, double roll, double pitch, double yaw);
  /// Rotation by `angle_rad` about the unit `axis`.
  static cv::Matx33d axisAngle(const cv::Vec3d& axis, double angle_rad);
  /// Yaw (about +z) of the rotated x axis, radians.
  double yaw() const;
};

/// Angle of the rotation R_a^T * R_b, radians.
double rotationAngle(const cv::Matx33d& a, const cv::Matx33d& b);

/// Pinhole camera with plumb_bob distortion (k1, k2, p1, p2, k3), ROS/OpenCV convention: the
/// centre of pixel (0, 0) is at (0, 0); the optical frame has z forward, x right, y down.
struct CameraIntrinsics {
  int width = 1280;
  int height = 1024;
  double fx = 2400.0;  ///< pixels
  double fy = 2400.0;  ///< pixels
  double cx = 639.5;   ///< pixels
  double cy = 511.5;   ///< pixels
  std::array<double, 5> distortion{{-0.08, 0.06, 0.0004, -0.0003, 0.0}};  ///< k1 k2 p1 p2 k3

  /// The reference device of ground-node.md (1280 x 1024, fx 2400 px) scaled to another size
  /// and focal length; the principal point sits near, not at, the centre.
  static CameraIntrinsics referenceDevice(int width = 1280, int height = 1024, double focal_px = 2400.0);

  /// Distorts normalized coordinates (x/z, y/z).
  cv::Vec2d distortNormalized(const cv::Vec2d& xy) const;
  /// Inverse of distortNormalized (fixed-point iteration, converges for the mild distortion of a
  /// long lens).
  cv::Vec2d undistortNormalized(const cv::Vec2d& xy_distorted) const;
  /// Projects a point in the optical frame to raw (distorted) pixels; false when z <= 0.
  bool project(const cv::Vec3d& p_camera, cv::Vec2d* pixel) const;
  /// Unit-z ray (x, y, 1) through the raw pixel.
  cv::Vec3d ray(const cv::Vec2d& pixel) const;
};

/// The same intrinsics as camera_info data (plumb_bob), the pipeline's input.
CameraCalibration toCalibration(const CameraIntrinsics& intrinsics);

/// The same rigid transform as the pipeline's Pose.
ground_node_localization::Pose toCorePose(const Pose& pose);

/// How far a "calibrated" camera_info is from the true optics. Each amount is exact in size and
/// random in sign/direction (drawn from a seed), so that tests can check it.
struct CalibrationError {
  double focal_relative = 0.003;   ///< |fx_cal / fx - 1| and |fy_cal / fy - 1|
  double principal_point_px = 1.5; ///< |(cx, cy)_cal - (cx, cy)|
  double distortion = 0.004;       ///< |k1_cal - k1| and |k2_cal - k2|
};

/// The calibration a user would have measured for `truth`: off by `error`.
CameraIntrinsics perturbCalibration(const CameraIntrinsics& truth, const CalibrationError& error, std::uint64_t seed);

/// The mount's calibration error the simulator's bags and the tracking benchmark use: ground-node.md's
/// "off by about 5 mm and 0.3 degrees", read as the error's size (perturbPose).
constexpr double kMountErrorM = 0.005;
constexpr double kMountErrorRad = 0.3 * 3.14159265358979323846 / 180.0;

/// A rigid mount known only approximately: `truth` moved by exactly `translation_m` in a random
/// direction and rotated by exactly `rotation_rad` about a random axis.
Pose perturbPose(const Pose& truth, double translation_m, double rotation_rad, std::uint64_t seed);

/// Deterministic 64-bit mixing (splitmix64) of a seed and values; the simulator's only source
/// of randomness besides std::mt19937_64 seeded from it.
std::uint64_t mixSeed(std::uint64_t seed, std::uint64_t a, std::uint64_t b = 0, std::uint64_t c = 0);

}  // namespace sim
}  // namespace ground_node_localization
