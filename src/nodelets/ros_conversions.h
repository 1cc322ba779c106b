// Conversions between ROS messages and the core's types, shared by the nodelets. No algorithm
// here: copying fields, wrapping buffers, checking encodings.
#pragma once

#include <cv_bridge/cv_bridge.h>
#include <geometry_msgs/Pose.h>
#include <geometry_msgs/Transform.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/CompressedImage.h>
#include <sensor_msgs/Image.h>
#include <sensor_msgs/image_encodings.h>

#include <mutex>
#include <string>

#include "ground_node_localization/CodeReading.h"
#include "ground_node_localization/NodeRegion.h"
#include "ground_node_localization/TrackingState.h"
#include "ground_node_localization/camera_model.h"
#include "ground_node_localization/code_reader.h"
#include "ground_node_localization/node_detector.h"
#include "ground_node_localization/node_tracker.h"
#include "ground_node_localization/pose_estimator.h"

namespace ground_node_localization {

/// The encodings the pipeline takes (interface.md, "Inputs").
bool isSupportedEncoding(const std::string& encoding);

/// An 8-bit grey view of `image`: the message's own buffer for mono8 (no copy, `holder` keeps it
/// alive), a converted copy for bgr8, rgb8, bgra8, rgba8 and mono16 (scaled to the bit depth the
/// stream uses, tracked in *mono16_bits: a 12-bit sensor's 0..4095 becomes 0..255; null: 16 bits).
/// Empty
/// string on success, else what is wrong and what to do about it.
std::string toMono8(const sensor_msgs::ImageConstPtr& image, cv_bridge::CvImageConstPtr* holder, cv::Mat* mono8,
                    int* mono16_bits = nullptr);

/// The grey frame of a sensor_msgs/CompressedImage (compressed_image_transport's "jpeg"/"png" formats,
/// or any driver's JPEG or PNG: mono or colour, 8 or 16 bits), decoded with cv::imdecode; 16-bit PNG is
/// scaled as toMono8 scales mono16 (*mono16_bits). The codec is told by the data's signature, and the
/// size read from its header is checked against the limits of raw images before anything is decoded (a
/// corrupt header never makes a huge allocation). Refused: compressedDepth, other codecs, truncated or
/// corrupt data. Empty string on success, else what is wrong and what to do about it.
std::string decodeCompressedToMono8(const sensor_msgs::CompressedImage& compressed, cv::Mat* mono8,
                                    int* mono16_bits = nullptr);

/// The same frame as a mono8 sensor_msgs/Image with the compressed message's header: what the raw path
/// (toMono8, the later stages) takes. Null, with the reason in *error, when it does not decode.
sensor_msgs::ImagePtr compressedToMono8Image(const sensor_msgs::CompressedImage& compressed, std::string* error,
                                             int* mono16_bits = nullptr);

/// The image topic a compressed topic carries (`/camera/image_raw/compressed` -> `/camera/image_raw`;
/// any other name is returned as it is).
std::string baseImageTopic(const std::string& topic);

CameraCalibration calibrationFromCameraInfo(const sensor_msgs::CameraInfo& info);

/// Rebuilds the camera model only when camera_info changes (the usual case: it never does).
class CameraModelCache {
 public:
  /// The model for `info`, or nullptr with the reason in *error (zero or inconsistent calibration).
  const CameraModel* update(const sensor_msgs::CameraInfo& info, std::string* error);

 private:
  sensor_msgs::CameraInfo last_;
  bool have_last_ = false;
  bool last_valid_ = false;
  std::string last_error_;
  CameraModel model_;
};

/// Detects time running backwards (a bag loop, a restarted simulation): the caller resets its state.
class TimeJumpDetector {
 public:
  /// True when `stamp_sec` is earlier than the previous stamp by more than `tolerance_sec`.
  bool jumpedBack(double stamp_sec, double tolerance_sec = 1e-3);
  void reset() { have_last_ = false; }

 private:
  double last_ = 0.0;
  bool have_last_ = false;
};

void fillRegionMsg(const NodeDetectorResult& result, NodeRegion* msg);
NodeRoi roiFromMsg(const NodeRegion& msg);
/// A predicted node's region (found_by FOUND_BY_TRACKING) and what CodeReader verifies it with.
void fillPredictionMsg(const PredictedNode& node, const TrackerParams& params, NodeRegion* msg);
/// What GridFinder::verify is seeded with, and the gate (node: centre and its covariance; params:
/// window_sigmas and window_margin_px), from a tracked region. False when the region is not tracked or
/// holds a value that cannot be used (not finite).
bool predictionFromMsg(const NodeRegion& msg, GridPrediction* prediction, PredictedNode* gate, TrackerParams* params);
/// Several nodes in view: the other predicted nodes to verify beside the target (jointNodeIndices).
void fillJointPredictionsMsg(const TrackPrediction& prediction, const std::vector<int>& indices,
                             const TrackerParams& params, NodeRegion* msg);
/// One other predicted node of a tracked region: what verify is seeded with and its gate.
struct JointPrediction {
  GridPrediction grid;
  PredictedNode gate;
};
/// The region's other predicted nodes. False (and `error` says why) when the arrays' lengths disagree
/// or a value is not finite; then none is used.
bool jointPredictionsFromMsg(const NodeRegion& msg, std::vector<JointPrediction>* out, std::string* error);
void fillJointGridsMsg(const std::vector<OtherNodeGrid>& grids, CodeReading* msg);
/// The other nodes' verified grids (labelled; min_cells the region's). False (and `error` says why) when
/// the arrays' lengths disagree or a value is not finite.
bool jointGridsFromMsg(const CodeReading& msg, std::vector<OtherNodeGrid>* out, std::string* error);
void fillTrackingStateMsg(const TrackState& state, TrackingState* msg);
/// False (and `error` says why) when a field is not finite.
bool trackStateFromMsg(const TrackingState& msg, TrackState* state, std::string* error);
void fillCodeReadingMsg(const CodeReadResult& result, CodeReading* msg);
void fillGridMsg(const NodeGrid& grid, CodeReading* msg);
NodeGrid gridFromMsg(const CodeReading& msg);
CodeReadResult codesFromMsg(const CodeReading& msg);
void appendTimes(const StageTimes& times, std::vector<std::string>* names, std::vector<float>* ms);

geometry_msgs::Pose toPoseMsg(const Pose& pose);
Pose fromTransformMsg(const geometry_msgs::Transform& transform);
Pose fromPoseMsg(const geometry_msgs::Pose& pose);

}  // namespace ground_node_localization
