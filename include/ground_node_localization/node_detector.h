// Stage 1 of the core pipeline: find the node in a raw frame and gate on focus.
//
// As in the paper: ORB features of a reference node image (rendered from the node model with
// libdmtx's encoder, or supplied by the user) are matched against the frame's ORB features, the
// matched keypoints are clustered with K-means (at most 3 clusters, seeded per frame so that the
// same image gives the same result, clusters closer than a threshold merged) and the biggest
// cluster centres the region of interest. The focus measure (variance of the Laplacian of the
// lightly smoothed 8-bit region) is compared with alpha times the region's mean intensity.
//
// Speed: ORB runs on a frame decimated by `decimation` (the paper ran it on the full,
// undistorted frame: decimation = 1 and PipelineParams::undistort_full_frame give that variant).
#pragma once

#include <string>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>

#include "ground_node_localization/camera_model.h"
#include "ground_node_localization/node_model.h"
#include "ground_node_localization/pipeline_types.h"

namespace ground_node_localization {

struct NodeDetectorParams {
  // --- ORB on the frame
  int decimation = 2;                ///< [1, 8] ORB runs on the frame shrunk by this factor (1 = full frame)
  int orb_max_features = 700;        ///< [50, 10000] keypoints kept per frame
  int orb_fast_threshold = 12;       ///< [1, 100] FAST threshold, grey levels
  int orb_levels = 2;                ///< [1, 8] pyramid levels
  double orb_scale_factor = 1.4;     ///< [1.05, 2.0] pyramid scale step
  // --- matching against the reference node
  int max_match_distance = 56;       ///< [1, 256] Hamming distance under which a frame keypoint is a node feature
  double match_ratio = 0.0;          ///< [0, 1] Lowe ratio on the two best reference matches; 0 = off (the
                                     ///< reference is self-similar, codes differ between nodes)
  double reference_squeeze = 0.6;    ///< [0, 1) also match a copy of the reference squeezed to this fraction along
                                     ///< one axis (oblique views); 0 = off
  // --- clustering
  int max_clusters = 3;              ///< [1, 3] K-means clusters
  int kmeans_attempts = 3;           ///< [1, 10] K-means restarts (RNG seeded per frame: deterministic)
  double cluster_merge_distance = 2.0;  ///< [0, 10] clusters whose centres are closer than this many times the
                                        ///< larger cluster's RMS radius merge
  int min_cluster_features = 12;     ///< [1, 1000] features the biggest cluster needs to go on
  // --- region of interest
  double min_node_distance_m = 0.5;  ///< [0.1, 10] nearest camera-to-node distance searched
  double max_node_distance_m = 2.5;  ///< [min, 20] farthest camera-to-node distance searched
  double roi_margin = 1.8;           ///< [1, 4] ROI side = this times the sticker side estimated from the cluster
  // --- fallback when ORB finds too little (motion blur)
  bool bright_square_fallback = true;  ///< [bool] look for the bright sticker itself (box means, integral image);
                                       ///< taken only when its region is blurred (not sharp): on a sharp frame
                                       ///< ORB's verdict (min_cluster_features) stands
  double bright_square_min_contrast = 0.15; ///< [0, 1] (inner - ring) / (inner + ring) mean brightness it needs
  // --- blur gate
  double blur_alpha = 0.63;          ///< [0, 100] sharp when var(Laplacian) > alpha * mean intensity, both on the
                                     ///< sticker-sized centre of the ROI. Calibrated on the simulator with
                                     ///< `benchmark_pipeline --calibrate-blur`: stills at 1.0-1.5 m with 0-2
                                     ///< modules of motion blur, "sharp" = at most half a module; 0.63 gave the
                                     ///< best balanced accuracy (85 %). The paper's 0.2 belonged to its camera.
  double blur_gaussian_sigma_px = 0.8;  ///< [0, 5] the light Gaussian before the Laplacian (0 = none)
  // --- output
  bool keep_keypoints = false;       ///< keep the matched keypoints in the result (annotation)

  /// Empty when every field is in range, else "NAME = VALUE: must be ...".
  std::string validate() const;
};

/// One K-means cluster of matched keypoints, raw pixels.
struct FeatureCluster {
  cv::Point2f centre;
  float rms_radius_px = 0.0f;
  int feature_count = 0;
};

/// The region of interest handed from NodeDetector to the later stages (small enough for a ROS
/// message: a rectangle, a centre, the clusters, the focus measure).
struct NodeRoi {
  cv::Rect rect;                          ///< raw pixels, clipped to the image
  cv::Point2f centre;                     ///< raw pixels, centre of the biggest cluster
  std::vector<FeatureCluster> clusters;   ///< after merging, biggest first (at most max_clusters)
  int feature_count = 0;                  ///< matched features in the biggest cluster
  float sticker_px = 0.0f;                ///< estimated side of the sticker, raw pixels (sizes the later stages)
  float min_code_px = 0.0f;               ///< smallest code side, raw pixels, the camera geometry allows
  float max_code_px = 0.0f;               ///< largest code side, raw pixels
  float focus_measure = 0.0f;             ///< variance of the Laplacian in the ROI
  float mean_intensity = 0.0f;            ///< mean grey level in the ROI
  bool sharp = false;                     ///< focus_measure > blur_alpha * mean_intensity
  bool at_border = false;                 ///< the unclipped ROI left the image
};

struct NodeDetectorResult {
  bool found = false;                     ///< a region of interest for the next stages
  FailureReason reason = FailureReason::kNone;
  std::string detail;                     ///< human-readable addition to the reason
  NodeRoi roi;
  int frame_keypoints = 0;                ///< ORB keypoints in the frame
  int matched_keypoints = 0;              ///< of which matched the reference
  std::vector<cv::Point2f> keypoints_px;  ///< matched keypoints, raw pixels (keep_keypoints only)
  std::vector<int> keypoint_cluster;      ///< cluster index of each (keep_keypoints only)
  StageTimes times;                       ///< "decimate", "orb", "match", "cluster", "focus"
};

class NodeDetector {
 public:
  /// `reference_mono8`: a user-supplied image of one node (any size, node filling most of it); empty =
  /// render one from the model (renderReferenceNode). Throws std::invalid_argument on bad params.
  NodeDetector(const NodeModel& model, const NodeDetectorParams& params, const cv::Mat& reference_mono8 = cv::Mat());

  /// `image`: mono8, may wrap a foreign buffer (never copied whole). Not thread-safe (one per thread).
  NodeDetectorResult detect(const cv::Mat& image, const CameraModel& camera);

  const NodeDetectorParams& params() const { return params_; }
  /// Reference keypoints (for inspection and tests; built on the first detect()).
  int referenceFeatureCount() const { return static_cast<int>(reference_keypoints_.size()); }

  /// Synthetic top view of node `node_id` with codes from libdmtx's encoder: white sticker on a mid-grey
  /// surround, `module_px` pixels per module.
  static cv::Mat renderReferenceNode(const NodeModel& model, long long node_id, double module_px);

  /// Focus measure of an 8-bit region: variance of the Laplacian after a Gaussian of sigma (0 = none).
  static double focusMeasure(const cv::Mat& region_mono8, double gaussian_sigma_px, double* mean_intensity);

 private:
  void buildReference(const CameraModel& camera);
  NodeDetectorResult detectWithOrb(const cv::Mat& image, const CameraModel& camera);
  void brightSquareFallback(const cv::Mat& image, const CameraModel& camera, NodeDetectorResult* result);

  NodeModel model_;
  NodeDetectorParams params_;
  cv::Ptr<cv::ORB> orb_;
  cv::BFMatcher matcher_{cv::NORM_HAMMING};
  cv::Mat user_reference_;
  double reference_fx_ = 0.0;  // focal length the reference features were built for
  std::vector<cv::KeyPoint> reference_keypoints_;
  cv::Mat reference_descriptors_;
  cv::Mat decimated_;  // reused buffer
};

}  // namespace ground_node_localization
