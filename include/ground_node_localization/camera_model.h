// Camera model from camera_info data (sensor_msgs/CameraInfo fields, ROS-free): validation,
// point undistortion and projection, and the ROS camera calibration YAML (camera.yaml) loader.
//
// The pipeline works on the raw (distorted) image and undistorts only points: the grid and the
// codes are found in raw pixels, the final pose is refined against the distortion model itself.
// Over a region of ~200 px the distortion is locally close to affine, so undistorting the region
// of interest would not change what the detectors see and would cost a remap per frame; it does
// not pay. Whole-frame undistortion is kept for the paper's literal variant (undistortImage()).
#pragma once

#include <array>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "ground_node_localization/pipeline_types.h"

namespace ground_node_localization {

/// The fields of a sensor_msgs/CameraInfo that matter here (row-major arrays as in the message).
struct CameraCalibration {
  std::string camera_name;
  int width = 0;                       ///< pixels
  int height = 0;                      ///< pixels
  std::string distortion_model;        ///< "plumb_bob" (5 coefficients) or "rational_polynomial" (8)
  std::vector<double> D;               ///< k1 k2 p1 p2 k3 [k4 k5 k6]
  std::array<double, 9> K{};           ///< intrinsic matrix of the raw image
  std::array<double, 9> R{{1, 0, 0, 0, 1, 0, 0, 0, 1}};  ///< rectification (identity for a mono camera)
  std::array<double, 12> P{};          ///< projection of the rectified image (all zero: derive from K)

  /// Empty when usable, else the reason (zero or non-finite focal length, focal length outside 0.1 to
  /// 20 x the image width, principal point outside the image, unknown model, wrong number of
  /// coefficients, |D| > 1000, non-orthonormal R, zero size or over 16384 px a side / 64 Mpx, ...).
  std::string validationError() const;
};

/// Reads a ROS camera calibration YAML (image_width, image_height, camera_name, camera_matrix,
/// distortion_model, distortion_coefficients, rectification_matrix, projection_matrix; the
/// camera_calibration_parsers format). Throws std::runtime_error "FILE: reason".
CameraCalibration loadCameraCalibrationYaml(const std::string& path);
/// The same from YAML text; `path` names it in errors. Throws std::runtime_error only.
CameraCalibration parseCameraCalibrationYaml(const std::string& text, const std::string& path);
/// Writes the same format (the tests' and the tools' way to hand a camera around).
std::string cameraCalibrationToYaml(const CameraCalibration& calibration);

/// A validated camera. Cheap to copy (OpenCV matrices are shared).
class CameraModel {
 public:
  CameraModel() = default;
  /// Throws std::invalid_argument with calibration.validationError() when it is not usable.
  explicit CameraModel(const CameraCalibration& calibration);
  /// Empty model and the reason in *error when the calibration is not usable.
  static bool create(const CameraCalibration& calibration, CameraModel* model, std::string* error);

  bool valid() const { return width_ > 0; }
  const CameraCalibration& calibration() const { return calibration_; }
  cv::Size imageSize() const { return {width_, height_}; }
  const cv::Matx33d& cameraMatrix() const { return camera_matrix_; }
  /// Distortion coefficients as OpenCV wants them (1 x 5 or 1 x 8, CV_64F).
  const cv::Mat& distortion() const { return distortion_; }
  double fx() const { return camera_matrix_(0, 0); }
  double fy() const { return camera_matrix_(1, 1); }
  bool hasDistortion() const { return has_distortion_; }

  /// Raw pixels -> normalized coordinates on the z = 1 plane of the optical frame.
  std::vector<cv::Point2d> undistortToNormalized(const std::vector<cv::Point2d>& raw_px) const;
  /// Raw pixels -> ideal (undistorted) pixels with the same camera matrix.
  std::vector<cv::Point2d> undistortToIdeal(const std::vector<cv::Point2d>& raw_px) const;
  /// Normalized coordinates -> raw pixels.
  std::vector<cv::Point2d> distortNormalized(const std::vector<cv::Point2d>& normalized) const;
  /// Points in the frame of `object_in_camera` (e.g. the node frame) -> raw pixels.
  std::vector<cv::Point2d> project(const std::vector<cv::Point3d>& object_points, const Pose& object_in_camera) const;
  /// Viewing ray (unit vector in the optical frame) of a raw pixel.
  cv::Vec3d ray(const cv::Point2d& raw_px) const;

  /// Whole-frame undistortion (the paper's literal variant): remap maps are built on first use.
  void undistortImage(const cv::Mat& raw, cv::Mat* undistorted) const;
  /// The pinhole model of undistortImage()'s output (same camera matrix, no distortion).
  CameraModel undistortedModel() const;

 private:
  CameraCalibration calibration_;
  int width_ = 0;
  int height_ = 0;
  cv::Matx33d camera_matrix_ = cv::Matx33d::eye();
  cv::Mat distortion_;
  bool has_distortion_ = false;
  mutable cv::Mat map_x_, map_y_;  // cached remap tables (fixed-point), undistortImage() only
};

}  // namespace ground_node_localization
