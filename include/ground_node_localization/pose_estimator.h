// Stage 3 of the core pipeline: the orientation of a found grid (grid_finder.h), PnP and the four
// candidates.
//
// Orientation: a decoded code fixes it (its cell index and its finder L); else the corner cell
// with the lowest intensity standard deviation (the solid cell 0), when clearly below the other
// corners; else ambiguous.
//
// Pose: IPPE on the 9 points gives two solutions (the planar flip); the flip is resolved by their
// reprojection error ratio, else by the mount's prior on the floor normal; the chosen one is
// refined (Levenberg-Marquardt in raw pixels, through the distortion model). The four candidates
// are that pose turned by k * 90 degrees about the node's z axis, the most likely first. The
// covariance comes from the PnP Jacobian and the residuals, plus the stated calibration
// uncertainty (a few tenths of a percent of focal length, a pixel or two of principal point), so
// that it stays honest when the calibration is slightly off.
#pragma once

#include <array>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "ground_node_localization/camera_model.h"
#include "ground_node_localization/code_reader.h"
#include "ground_node_localization/grid_finder.h"
#include "ground_node_localization/node_detector.h"
#include "ground_node_localization/node_map.h"
#include "ground_node_localization/node_model.h"
#include "ground_node_localization/pipeline_types.h"
#include "ground_node_localization/wearer_pose.h"

namespace ground_node_localization {

struct PoseEstimatorParams {
  // --- identification
  int min_codes_to_identify = 2;     ///< [1, 8] agreeing, well-placed codes needed to take the node id from them
                                     ///< (2: a single misread can never identify; fewer codes still orient)
  // --- orientation
  double corner_std_ratio = 0.6;     ///< [0, 1] corner orientation when the lowest corner std-dev is below
                                     ///< this fraction of the second lowest
  double corner_window = 0.6;        ///< [0.2, 1] side of the sampled corner window, fraction of the cell size
  double solid_cell_ratio = 0.75;    ///< [0, 1] a verified (labelled) grid is refused as a pitch off when a cell
                                     ///< other than 0 is the darkest and the next darkest has less than this
                                     ///< share of its darkness below the paper (0: never)
  // --- pose
  double flip_error_ratio = 1.5;     ///< [1, 100] the IPPE solution with the lower RMS wins outright when the
                                     ///< other's RMS is this many times larger; else the normal prior decides
  bool use_normal_prior = true;      ///< [bool] use floor_normal_in_camera to resolve the flip
  cv::Vec3d floor_normal_in_camera{0.0, -0.64, -0.77};  ///< expected floor normal (node +z) in the optical frame;
                                     ///< default: the reference mount, 50 degrees below horizontal
  double normal_prior_min_difference_rad = 0.0;  ///< [0, 1.5] the prior decides the flip only when one
                                     ///< solution's normal is this much closer to it than the other's (0: always;
                                     ///< looking straight down neither is closer and the flip stays a guess)
  double max_rms_px = 2.5;           ///< [0.1, 20] above: bad_geometry
  double cell_outlier_ratio = 0.0;   ///< [0, 100] > 0 (opt-in, README "Known limits"): a labelled (verified) grid
                                     ///< drops its worst cell, down to its min_cells, while that cell's residual
                                     ///< is over this many times the fit's median residual (a code half under a
                                     ///< shoe) ...
  double min_outlier_residual_px = 1.0;  ///< [0, 20] ... and over this; an RMS over max_rms_px drops it too
  double min_depth_m = 0.1;          ///< [0, 10] a node nearer than this (or behind the camera): bad_geometry
  double max_depth_m = 6.0;          ///< [min, 100] a node farther than this: bad_geometry
  double min_pixel_sigma_px = 0.08;  ///< [0, 5] floor of the image noise the covariance assumes
  double focal_length_sigma = 0.003; ///< [0, 0.1] relative calibration uncertainty of fx, fy in the covariance
  double principal_point_sigma_px = 1.5;  ///< [0, 20] calibration uncertainty of cx, cy in the covariance

  std::string validate() const;
};

/// kPrediction: the grid was verified against the tracker's prediction (its cell order is the node's).
enum class OrientationSource { kAmbiguous = 0, kCode = 1, kCorner = 2, kPrediction = 3 };
enum class IdentificationSource { kNone = 0, kDecoded = 1 };
const char* orientationName(OrientationSource source);      ///< "ambiguous", "code", "corner", "prediction"
const char* identificationName(IdentificationSource source);  ///< "none", "decoded"

/// What the grid search saw (annotation, debugging).
struct GridDebug {
  std::vector<cv::Point2f> peaks_px;  ///< correlation peak centroids, raw pixels
  bool by_find_circles_grid = false;  ///< false: the lattice fallback found it
  bool by_blur_model = false;         ///< placed by the smeared-sticker fit (GridFinder::fitBlurred)
  double smear_factor = 0.0;          ///< that fit's smear over the predicted one (NodeGrid::smear_factor)
  double code_px = 0.0;               ///< code side hypothesis that found the grid, raw pixels
  std::array<float, 4> corner_std{};  ///< intensity std-dev of corner cells 0, 2, 6, 8 (in the chosen order)
};

/// Another map node verified in the same frame as the target (several nodes in view, node_tracker.h):
/// its grid, labelled by its own prediction.
struct OtherNodeGrid {
  long long node_id = -1;
  NodeGrid grid;
};

struct PoseResult {
  bool fix = false;                        ///< grid found and camera pose against the node computed
  FailureReason reason = FailureReason::kNone;
  std::string detail;
  std::array<cv::Point2f, 9> image_points{};  ///< the 9 cell centres, raw pixels, cell order 0..8 of the
                                              ///< chosen candidate
  OrientationSource oriented_by = OrientationSource::kAmbiguous;
  float candidate_margin = 0.0f;           ///< how clearly the chosen candidate beat the next: corner: second
                                           ///< lowest / lowest std-dev; code: number of agreeing codes + 1; else 1
  long long node_id = -1;                  ///< -1 when unknown
  IdentificationSource identified_by = IdentificationSource::kNone;
  /// Pose of the camera's optical frame in the node frame, the four 90 degree candidates, chosen first
  /// (candidate k = chosen turned by k * 90 degrees about node +z).
  std::vector<Pose> camera_in_node;
  /// The same in the node map's frame; empty when the node is unknown.
  std::vector<Pose> camera_in_map;
  /// Covariance of camera_in_node[0]: position (m) then rotation (rad, small angles about the node
  /// frame's x, y, z), 6 x 6, the ROS PoseWithCovariance order.
  cv::Matx66d covariance = cv::Matx66d::zeros();
  /// The part of `covariance` that the camera calibration's uncertainty gives: it recurs on every
  /// fix with this camera from a similar view, so fusing fixes does not average it out.
  cv::Matx66d calibration_covariance = cv::Matx66d::zeros();
  float reprojection_error_px = 0.0f;      ///< RMS over the measured points (9, fewer for a partial node)
  std::array<bool, 9> cells_used{{true, true, true, true, true, true, true, true, true}};  ///< lattice order: the
                                           ///< cells the pose was solved from (a labelled grid's, less outliers)
  int cellsUsed() const {
    int n = 0;
    for (bool u : cells_used) n += u;
    return n;
  }
  float flip_error_ratio = 0.0f;           ///< RMS of the rejected IPPE solution / RMS of the chosen one
  /// A smeared sticker's fix that kept the prediction's tilt (the odometry's through the mount): the
  /// Localizer's tilt prior would count that tilt twice.
  bool tilt_held = false;
  std::vector<DecodedCode> accepted_codes;
  std::vector<DecodedCode> refused_codes;  ///< including those refused here for their grid position
  /// Several nodes in view (estimateJoint): the node camera_in_node is relative to (the predicted
  /// target; -1 for a one-node fix) and the other map nodes whose cells went into the same PnP.
  long long joint_target_id = -1;
  std::vector<long long> joint_node_ids;
  /// A joint fix: `covariance` holds the survey's share (every node's, the target's included; and so
  /// does calibration_covariance, since it recurs), so the Localizer does not add the target's survey
  /// again. false for a one-node fix, whose survey share the Localizer adds as the node's own.
  bool survey_in_covariance = false;
  GridDebug grid;
  StageTimes times;                        ///< "grid", "orientation", "pnp"
};

class PoseEstimator {
 public:
  /// `node_map` may be null (no warehouse poses); it must outlive the estimator. Throws
  /// std::invalid_argument on bad params.
  PoseEstimator(const NodeModel& model, const NodeMap* node_map, const PoseEstimatorParams& params);

  /// `image`: mono8 raw frame (any step, not copied); `grid` from GridFinder::find on it; `codes` from
  /// CodeReader (may be null). Not thread-safe (one per thread).
  PoseResult estimate(const cv::Mat& image, const CameraModel& camera, const NodeGrid& grid,
                      const CodeReadResult* codes = nullptr);

  /// Several nodes in view: `grid` is the predicted target's (`target_id`), labelled, and `others` the
  /// other predicted nodes verified in the same frame. One PnP (generalised least squares from the
  /// target's own fix: a node's cells are placed in the target's frame by the surveyed map, and move
  /// together with its survey error, `survey`) uses every measured cell of all of them; a node whose
  /// own reprojection RMS exceeds max_rms_px is left out. camera_in_node stays
  /// relative to the target (the four turns about it), with the joint covariance and
  /// survey_sensitivity. The one-node fix of estimate() is returned unchanged when no other node
  /// fits, the grid is not in the target's cell order, or its codes name another node.
  PoseResult estimateJoint(const cv::Mat& image, const CameraModel& camera, const NodeGrid& grid, long long target_id,
                           const std::vector<OtherNodeGrid>& others, const SurveyUncertainty& survey,
                           const CodeReadResult* codes = nullptr);

  const PoseEstimatorParams& params() const { return params_; }

 private:
  NodeModel model_;
  const NodeMap* node_map_;
  PoseEstimatorParams params_;
};

}  // namespace ground_node_localization
