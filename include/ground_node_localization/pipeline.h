// The core pipeline chained: NodeDetector -> GridFinder -> CodeReader -> PoseEstimator, for the tools, the
// benchmark and the tests (the nodelets run the stages separately). Also the detect_image JSON
// (shared/spec/interface.md) and the annotated view.
#pragma once

#include <memory>
#include <string>

#include <opencv2/core.hpp>

#include "ground_node_localization/camera_model.h"
#include "ground_node_localization/code_reader.h"
#include "ground_node_localization/grid_finder.h"
#include "ground_node_localization/node_detector.h"
#include "ground_node_localization/node_map.h"
#include "ground_node_localization/node_tracker.h"
#include "ground_node_localization/pose_estimator.h"

namespace ground_node_localization {

struct PipelineParams {
  NodeDetectorParams detector;
  GridFinderParams grid;
  CodeReaderParams reader;
  PoseEstimatorParams estimator;
  TrackerParams tracker;              ///< predict-then-verify, when process() is given a prediction
  SurveyUncertainty survey;           ///< the node map's survey (a fix from several nodes weighs by it)
  bool undistort_full_frame = false;  ///< [bool] the paper's literal variant: remap the whole frame first
  bool decode_without_grid = false;   ///< [bool] search the whole ROI for codes when no grid was found (costs up
                                      ///< to reader.time_budget_ms on frames that cannot give a fix)

  /// The paper's literal variant, for timing beside ours: whole-frame undistortion, ORB on the full
  /// frame (2000 features, 4 levels) against one top-view reference, no bright-square fallback,
  /// centroid-only cell refinement. The later stages (grid, per-cell decoding, PnP) are shared.
  static PipelineParams paperLiteral();
  /// Empty when valid, else "detector.NAME = VALUE: ..." for the first bad field.
  std::string validate() const;
};

/// Which path found the node (NodeDetection's FOUND_BY_* numbering).
enum class FoundBy { kNone = 0, kSearch = 1, kTracking = 2 };
const char* foundByName(FoundBy found_by);  ///< "none", "search", "tracking"

struct PipelineResult {
  bool fix = false;                    ///< pose.fix
  FoundBy found_by = FoundBy::kNone;   ///< the path that gave the region (and the fix, if any)
  long long predicted_node_id = -1;    ///< the node the prediction named (tracked frames)
  std::string tracking_reason;         ///< why the frame was not tracked ("" when it was): the prediction's
                                       ///< reason, or "verification_failed: ..." before a search
  FailureReason reason = FailureReason::kNone;
  std::string detail;
  NodeDetectorResult detection;
  CodeReadResult codes;
  PoseResult pose;                     ///< image_points always in raw pixels, also in the literal variant
  StageTimes times;                    ///< "undistort" (literal only), "predict_roi" and "verify" (tracked), "detect"
                                       ///< and "grid" (searched), "decode", "orientation", "pnp", then "total"
  double total_ms = 0.0;
};

class Pipeline {
 public:
  /// Throws std::invalid_argument on bad params or camera. `reference_mono8` as for NodeDetector.
  Pipeline(const NodeMap& node_map, const CameraModel& camera, const PipelineParams& params,
           const cv::Mat& reference_mono8 = cv::Mat());

  /// `image`: mono8 (bgr8 is converted); the camera's size. With a valid `prediction` (predictNodes on
  /// this frame) the predicted node is verified in its window instead of searching the frame (ORB); a
  /// failed verification searches when tracker.search_on_miss. Not with the literal variant.
  /// `odometry_names_nodes`: the caller's Localizer is trusted, so it names a searched node by
  /// projection, and codes that do not decode are not matched against the map (CodeReader::read).
  /// Without it, a frame that was not tracked matches them when its tracking reason says the
  /// odometry cannot name the node (identityNeedsCodes), or when there is no prediction at all.
  PipelineResult process(const cv::Mat& image, const TrackPrediction* prediction = nullptr,
                         bool odometry_names_nodes = false);

  const NodeMap& nodeMap() const { return node_map_; }
  const CameraModel& camera() const { return camera_; }
  const PipelineParams& params() const { return params_; }

 private:
  NodeMap node_map_;
  CameraModel camera_;
  CameraModel working_camera_;  // camera_ or its undistorted model (literal variant)
  PipelineParams params_;
  NodeDetector detector_;
  GridFinder grid_finder_;
  CodeReader reader_;
  PoseEstimator estimator_;
  cv::Mat undistorted_;  // reused buffer (literal variant)
};

/// One line of detect_image output (interface.md), no trailing newline.
std::string detectionJson(const std::string& image_name, const PipelineResult& result);
/// Draws ROI, clusters, keypoints, grid, orientation and id onto a BGR copy of `image`.
cv::Mat annotate(const cv::Mat& image, const PipelineResult& result);

}  // namespace ground_node_localization
