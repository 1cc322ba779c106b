// Types shared by the three stages of the core pipeline (NodeDetector -> CodeReader -> PoseEstimator)
// and by the Pipeline that chains them: rigid poses, stage timings, machine-readable failure reasons.
#pragma once

#include <array>
#include <chrono>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

namespace ground_node_localization {

/// Why a stage, or the whole pipeline, gave no fix. reasonName() gives the stable snake_case
/// names that the JSON output and NodeDetection.reason carry.
enum class FailureReason {
  kNone = 0,         ///< "" : there is a fix
  kBadImage,         ///< "bad_image": empty image, unsupported type, size not the calibration's
  kBadCalibration,   ///< "bad_calibration": no usable camera model
  kNoFeatures,       ///< "no_features": no frame keypoint matched the reference node
  kTooFewFeatures,   ///< "too_few_features": the biggest cluster holds fewer than min_cluster_features
  kNodeAtBorder,     ///< "node_at_border": the region of interest is cut by the image border
  kNoGrid,           ///< "no_grid": no 3 x 3 pattern of cells in the region of interest
  kBadGeometry,      ///< "bad_geometry": a grid, but PnP failed or its pose is implausible (RMS, depth, tilt)
};

/// Stable snake_case name of a reason ("" for kNone).
const char* reasonName(FailureReason reason);

/// Wall-clock time of one step, milliseconds.
struct StageTime {
  std::string name;
  double ms = 0.0;
};
using StageTimes = std::vector<StageTime>;

/// Monotonic stopwatch for StageTimes.
class Stopwatch {
 public:
  Stopwatch() : start_(std::chrono::steady_clock::now()) {}
  double elapsedMs() const {
    return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start_).count();
  }
  /// Elapsed ms since construction or the last lap, then restarts.
  double lapMs() {
    const auto now = std::chrono::steady_clock::now();
    const double ms = std::chrono::duration<double, std::milli>(now - start_).count();
    start_ = now;
    return ms;
  }

 private:
  std::chrono::steady_clock::time_point start_;
};


/// Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (Shepperd's method: stable near 180 deg).
cv::Vec4d quaternionFromRotation(const cv::Matx33d& rotation);

/// `rect` clipped to an image of `size`, in 64-bit arithmetic: the rectangle may come from a NodeRegion
/// message (uint32 fields cast to int), where cv::Rect's own area() and operator& overflow int. An
/// empty rectangle when nothing is left.
cv::Rect clipToImage(const cv::Rect& rect, const cv::Size& size);

/// Rigid transform of a child frame in a parent frame: p_parent = rotation * p_child + translation
/// (translation in metres).
struct Pose {
  cv::Matx33d rotation = cv::Matx33d::eye();
  cv::Vec3d translation{0.0, 0.0, 0.0};

  static Pose fromRvecTvec(const cv::Vec3d& rvec, const cv::Vec3d& tvec);
  /// Rotation of `angle_rad` about +z (a node turned on the floor).
  static Pose rotationZ(double angle_rad);
  Pose inverse() const;
  Pose operator*(const Pose& child) const;
  cv::Vec3d apply(const cv::Vec3d& p) const { return rotation * p + translation; }
  /// Unit quaternion (x, y, z, w) with w >= 0.
  cv::Vec4d quaternionXyzw() const;
  /// Angle of the rotation between this and other, radians.
  double angleTo(const Pose& other) const;
  /// The rotation with its heading (yaw about +z) taken out: roll and pitch, which gravity fixes and
  /// an odometry knows.
  cv::Matx33d tilt() const;
};

/// The 3 x 3 cell centres found by GridFinder::find, before the orientation is known. In
/// "lattice order" 3 * r + c (row r along the node's -y, column c along +x) with the handedness a
/// camera above the floor sees, so the order is the cell order of one of the node's four turns.
struct NodeGrid {
  bool found = false;
  FailureReason reason = FailureReason::kNone;  ///< kNoGrid, kNodeAtBorder, ... when not found
  std::string detail;
  std::array<cv::Point2f, 9> lattice_px{};      ///< raw pixels, sub-pixel refined
  double code_px = 0.0;                         ///< code side hypothesis that found it, raw pixels
  bool by_find_circles_grid = false;            ///< false: the lattice fallback found it
  std::vector<cv::Point2f> peaks_px;            ///< correlation peak centroids, raw pixels (annotation)
  /// Verified against a prediction (GridFinder::verify): lattice_px is in the node's own cell order, and
  /// only the cells with cell_found hold measured centres (the others are predicted).
  bool labelled = false;
  std::array<bool, 9> cell_found{{true, true, true, true, true, true, true, true, true}};
  /// Labelled grids: the fewest cells a pose may come from. PoseEstimator drops the cell that fits
  /// worst (a code half under a shoe, its centre pulled off) while the fit is bad and more remain.
  int min_cells = 9;
  /// Labelled grids: verified within a search disc under half a pitch of the prediction, so a lattice a
  /// pitch off the true one would need the prediction more than its search radius (window_sigmas) off.
  /// PoseEstimator's solid-cell check then disregards a dark cell whose darkness runs on past it (an
  /// occluder's, not the solid square's).
  bool pitch_off_outside_search = false;
  /// Placed by the smeared-sticker fit (GridFinder::fitBlurred), not measured cell by cell.
  bool by_blur_model = false;
  /// fitBlurred: the fitted smear's length over the predicted one (the prediction assumed an exposure;
  /// this factor times it is the exposure the smear shows, ExposureEstimator). 0 otherwise.
  double smear_factor = 0.0;
  /// > 0: the image error of each cell, raw pixels, when the residuals cannot tell it (the cells of
  /// fitBlurred lie on one placement); PoseEstimator's covariance assumes at least this.
  double pixel_sigma_px = 0.0;
  /// fitBlurred: the predicted pose (optical frame) whose tilt against the floor the fix keeps, and
  /// that tilt's sigma (0: none). A similarity correction of a smeared picture does not measure a tilt.
  Pose prior_node_in_camera;
  double prior_tilt_sigma_rad = 0.0;
  int cellsFound() const {
    int n = 0;
    for (bool f : cell_found) n += f;
    return n;
  }
  StageTimes times;                             ///< "grid" (search) or "verify"
};

}  // namespace ground_node_localization
