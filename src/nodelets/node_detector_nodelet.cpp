// NodeDetector: camera image + camera_info -> region of interest around a node and focus measure.
//
// Thin over the core's NodeDetector. Publishes, for every frame it receives, the mono8 image the
// later stages work on (ground_node/image: the camera's own message, same pointer, when it is
// mono8: nothing is copied or serialized inside the manager) and a NodeRegion (ground_node/region),
// also when the frame is refused or holds no node, so that the next stage never waits.
// The image is published for every frame, before its region, so that the later stages can pair the
// two by exact stamp (for a refused frame it is the input as received; they do not look at it).
// Subscribes to the camera only while someone listens (the rectify nodelet's lazy pattern), through
// image_transport (parameter ~image_transport: raw, compressed, ... with the plugin installed). Debian ships
// no compressed plugin: with ~image_transport compressed and none installed, this nodelet subscribes to
// <image topic>/compressed (sensor_msgs/CompressedImage) itself and decodes JPEG/PNG to mono8
// (ros_conversions.h) into the same path; raw images stay zero-copy.
//
// Predict-then-verify (node_tracker.h): while PoseEstimator's latest ground_node/tracking_state is
// trusted, the frame is predicted at its stamp (the odometry odom -> base from tf, waited for at most
// odometry_timeout, and the mount) and, when the prediction names one node, the region is that node's
// window: no ORB runs, CodeReader verifies the predicted lattice. Otherwise (no state, untrusted, the
// odometry missing, no node or an ambiguous window, or max_track_misses tracked frames in a row without
// a fix) the frame is searched as before; the region's tracking_reason says why.
#include <dynamic_reconfigure/server.h>
#include <image_transport/camera_common.h>
#include <image_transport/image_transport.h>
#include <nodelet/nodelet.h>
#include <pluginlib/class_list_macros.hpp>
#include <ros/ros.h>
#include <tf2_ros/buffer.h>
#include <tf2_ros/transform_listener.h>
#include <opencv2/imgcodecs.hpp>

#include <boost/thread/recursive_mutex.hpp>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <map>
#include <memory>
#include <mutex>

#include "ground_node_localization/NodeDetectorConfig.h"
#include "ground_node_localization/NodeRegion.h"
#include "ground_node_localization/TrackingState.h"
#include "ground_node_localization/node_detector.h"
#include "ground_node_localization/node_map.h"
#include "ground_node_localization/node_tracker.h"
#include "callback_guard.h"
#include "ros_conversions.h"
#include "nodelet_startup.h"
#include "stage_params.h"
#include "stage_diagnostics.h"

namespace ground_node_localization {

class NodeDetectorNodelet : public nodelet::Nodelet {
 public:
  // Inputs and timers stop first, so that no callback runs while the members go away.
  ~NodeDetectorNodelet() override {
    diagnostics_.stop();
    std::lock_guard<std::mutex> lock(connect_mutex_);
    image_sub_.shutdown();
    compressed_sub_.shutdown();
    info_sub_.shutdown();
    tracking_sub_.shutdown();
    // Disconnected, then the listener destroyed (joins its thread): no tf callback runs after this.
    if (tf_buffer_) tf_buffer_->_removeTransformsChangedListener(tf_changed_);
    tf_listener_.reset();
  }

 private:
  using Config = NodeDetectorConfig;

  void onInit() override;
  void connectCb();
  void onCameraInfo(const sensor_msgs::CameraInfoConstPtr& info);
  void onTrackingState(const TrackingStateConstPtr& state);
  void onTfChanged();  // the tf listener's thread: wakes a frame waiting for its odometry
  // Waits until tf can give odom -> base at `stamp`, at most `timeout_s` (wall time: in a bag replay the
  // clock may not move while this waits). Woken by each tf change, no polling.
  bool waitForOdometry(const std::string& odom_frame, const std::string& base_frame, const ros::Time& stamp,
                       double timeout_s);
  // The prediction for this frame, or false with `reason` (the frame is then searched).
  bool predict(const std_msgs::Header& header, const CameraModel& camera, TrackPrediction* prediction,
               std::string* reason);
  void onImage(const sensor_msgs::ImageConstPtr& image);
  void onCompressedImage(const sensor_msgs::CompressedImageConstPtr& compressed);
  void image(const sensor_msgs::ImageConstPtr& image, const Stopwatch& total);
  void onReconfigure(Config& config, uint32_t level);
  void publishRefused(const sensor_msgs::ImageConstPtr& image, const std::string& reason, const std::string& kind,
                      const std::string& message, double ms);

  NodeModel model_;
  std::shared_ptr<const NodeMap> node_map_;  // the nodes to predict
  cv::Mat reference_image_;
  std::unique_ptr<NodeDetector> detector_;  // frame path only

  std::mutex params_mutex_;  // guards pending_params_ and params_changed_
  NodeDetectorParams pending_params_;
  TrackerParams pending_tracker_params_;
  int pending_max_track_misses_ = 1;
  bool params_changed_ = true;
  TrackerParams tracker_params_;  // frame path only
  int max_track_misses_ = 1;      // frame path only
  boost::recursive_mutex config_mutex_;
  std::unique_ptr<dynamic_reconfigure::Server<Config>> reconfigure_server_;
  Config accepted_config_;  // what a refused reconfigure goes back to

  std::mutex info_mutex_;
  sensor_msgs::CameraInfoConstPtr latest_info_;
  CameraModelCache camera_cache_;  // frame path only
  TimeJumpDetector time_jump_;
  int mono16_bits_ = 8;  // frame path only: bit depth a mono16 stream uses (grows, never shrinks)

  std::mutex connect_mutex_;
  std::shared_ptr<image_transport::ImageTransport> it_;
  image_transport::Subscriber image_sub_;
  ros::Subscriber compressed_sub_;  // compressed without the image_transport plugin: decoded here
  ros::Subscriber info_sub_;
  std::string image_topic_;
  ros::WallTime first_image_at_;  // since (re)subscribing; a missing camera_info is an error 2 s after it
  ros::Publisher region_pub_;
  ros::Publisher image_pub_;

  std::mutex tracking_mutex_;
  TrackingStateConstPtr latest_tracking_;
  ros::Subscriber tracking_sub_;
  std::unique_ptr<tf2_ros::Buffer> tf_buffer_;
  std::unique_ptr<tf2_ros::TransformListener> tf_listener_;
  boost::signals2::connection tf_changed_;
  std::mutex tf_wait_mutex_;  // guards tf_changes_
  std::condition_variable tf_changed_cv_;
  unsigned long tf_changes_ = 0;  // counts tf changes, so that one between a test and the wait is not missed

  std::map<std::string, ros::WallTime> last_logged_;  // frame path only: per-kind error throttle
  StageDiagnostics diagnostics_;
};

void NodeDetectorNodelet::onInit() {
  ros::NodeHandle& nh = getNodeHandle();
  ros::NodeHandle& pnh = getPrivateNodeHandle();

  node_map_ = std::make_shared<const NodeMap>(loadNodeMapParam(pnh, getName()));
  model_ = node_map_->model();
  std::string reference_path;
  pnh.param("reference_image", reference_path, std::string());
  if (!reference_path.empty()) {
    reference_image_ = cv::imread(reference_path, cv::IMREAD_GRAYSCALE);
    if (reference_image_.empty()) {
      NODELET_FATAL("~reference_image '%s' cannot be read as an image: give a PNG/JPEG of one node, or leave it "
                    "empty to render the reference from the node model", reference_path.c_str());
      throw std::runtime_error("unreadable ~reference_image");
    }
  }

  accepted_config_ = startupConfig<Config>(pnh, getName(), "cfg/NodeDetector.cfg");
  pending_params_ = toParams(accepted_config_);
  pending_tracker_params_ = trackerParams(accepted_config_);
  // The tracker's parameters come from the same config; startupConfig checked only NodeDetectorParams.
  requireValid(pending_tracker_params_.validate(), getName(), "cfg/NodeDetector.cfg");
  pending_max_track_misses_ = accepted_config_.max_track_misses;
  reconfigure_server_.reset(new dynamic_reconfigure::Server<Config>(config_mutex_, pnh));
  reconfigure_server_->setCallback(
      boost::bind(&NodeDetectorNodelet::onReconfigure, this, boost::placeholders::_1, boost::placeholders::_2));

  diagnostics_.start(nh, pnh, getName(), "node detection");

  it_.reset(new image_transport::ImageTransport(nh));
  image_topic_ = nh.resolveName("camera/image_raw");
  // Tracking: PoseEstimator's state after each frame, and tf for the odometry and the mount (the
  // listener spins its own thread, so that a frame may wait for the odometry).
  tf_buffer_.reset(new tf2_ros::Buffer(ros::Duration(10.0)));
  tf_listener_.reset(new tf2_ros::TransformListener(*tf_buffer_, nh));
  tf_changed_ = tf_buffer_->_addTransformsChangedListener(boost::bind(&NodeDetectorNodelet::onTfChanged, this));
  tracking_sub_ = nh.subscribe("ground_node/tracking_state", 2, &NodeDetectorNodelet::onTrackingState, this);

  std::lock_guard<std::mutex> lock(connect_mutex_);
  const ros::SubscriberStatusCallback connect = boost::bind(&NodeDetectorNodelet::connectCb, this);
  region_pub_ = nh.advertise<NodeRegion>("ground_node/region", 5, connect, connect);
  image_pub_ = nh.advertise<sensor_msgs::Image>("ground_node/image", 5, connect, connect);
}

// Subscribes to the camera only while the region or the image is listened to.
// Subscribes to the camera only while the region or the image is listened to. subscribe() throws
// (TransportLoadException) when the transport's plugin is missing: reported, never thrown on.
void NodeDetectorNodelet::connectCb() {
  guarded(getName(), "connect", &diagnostics_, [&]() {
    std::lock_guard<std::mutex> lock(connect_mutex_);
    const bool wanted = region_pub_.getNumSubscribers() > 0 || image_pub_.getNumSubscribers() > 0;
    if (!wanted) {
      image_sub_.shutdown();
      compressed_sub_.shutdown();
      info_sub_.shutdown();
    } else if (!image_sub_ && !compressed_sub_) {
      ros::NodeHandle& nh = getNodeHandle();
      const image_transport::TransportHints hints("raw", ros::TransportHints(), getPrivateNodeHandle());
      const std::string& transport = hints.getTransport();
      std::string how = "transport " + transport;
      // The resolved name: a plugin appends its suffix (/compressed) to what it is given, and a remapping of
      // camera/image_raw would not apply to camera/image_raw/compressed.
      try {
        image_sub_ = it_->subscribe(image_topic_, 2, &NodeDetectorNodelet::onImage, this, hints);
      } catch (const image_transport::TransportLoadException& e) {
        if (transport != "compressed") {
          const std::string message = "image_transport '" + transport + "' is not installed (" + e.what() +
                                      "): install its plugin or set image_transport:=raw; no image is subscribed";
          NODELET_ERROR("%s", message.c_str());
          diagnostics_.refuse("transport_unavailable", message);
          return;
        }
        compressed_sub_ = nh.subscribe(image_topic_ + "/compressed", 2, &NodeDetectorNodelet::onCompressedImage, this);
        how = "sensor_msgs/CompressedImage on " + image_topic_ + "/compressed, decoded here: no compressed "
              "image_transport plugin is installed";
      }
      const std::string info_topic = image_transport::getCameraInfoTopic(image_topic_);
      info_sub_ = nh.subscribe(info_topic, 2, &NodeDetectorNodelet::onCameraInfo, this);
      first_image_at_ = ros::WallTime();
      NODELET_INFO("Subscribed to %s (%s) and %s", image_topic_.c_str(), how.c_str(), info_topic.c_str());
    }
  });
}

// A refused config goes back to the last accepted one: dynamic_reconfigure stores and advertises the
// config as this callback leaves it.
void NodeDetectorNodelet::onReconfigure(Config& config, uint32_t) {
  acceptOrRestore(getName(), &diagnostics_, config, &accepted_config_, [&]() {
    const NodeDetectorParams params = toParams(config);
    if (!acceptReconfigure(params, getName())) return false;
    std::lock_guard<std::mutex> lock(params_mutex_);
    const TrackerParams tracker = trackerParams(config);
    if (!acceptReconfigure(tracker, getName())) return false;
    pending_params_ = params;
    pending_tracker_params_ = tracker;
    pending_max_track_misses_ = config.max_track_misses;
    params_changed_ = true;
    return true;
  });
}

void NodeDetectorNodelet::onCameraInfo(const sensor_msgs::CameraInfoConstPtr& info) {
  std::lock_guard<std::mutex> lock(info_mutex_);
  latest_info_ = info;
}

void NodeDetectorNodelet::onTrackingState(const TrackingStateConstPtr& state) {
  guarded(getName(), "tracking_state", &diagnostics_, [&]() {
    std::lock_guard<std::mutex> lock(tracking_mutex_);
    latest_tracking_ = state;
  });
}

void NodeDetectorNodelet::onTfChanged() {
  {
    std::lock_guard<std::mutex> lock(tf_wait_mutex_);
    ++tf_changes_;
  }
  tf_changed_cv_.notify_all();
}

bool NodeDetectorNodelet::waitForOdometry(const std::string& odom_frame, const std::string& base_frame,
                                          const ros::Time& stamp, double timeout_s) {
  const auto deadline = std::chrono::steady_clock::now() +
                        std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                            std::chrono::duration<double>(std::isfinite(timeout_s) ? std::max(0.0, timeout_s) : 0.0));
  std::unique_lock<std::mutex> lock(tf_wait_mutex_);
  for (;;) {
    const unsigned long seen = tf_changes_;
    lock.unlock();
    if (tf_buffer_->canTransform(odom_frame, base_frame, stamp)) return true;
    lock.lock();
    if (!tf_changed_cv_.wait_until(lock, deadline, [&] { return tf_changes_ != seen; })) return false;
  }
}

bool NodeDetectorNodelet::predict(const std_msgs::Header& header, const CameraModel& camera,
                                  TrackPrediction* prediction, std::string* reason) {
  if (!tracker_params_.enabled) {
    *reason = "disabled";
    return false;
  }
  TrackingStateConstPtr msg;
  {
    std::lock_guard<std::mutex> lock(tracking_mutex_);
    msg = latest_tracking_;
  }
  if (!msg) {
    *reason = "no_tracking_state";
    return false;
  }
  if (msg->header.stamp > header.stamp) {  // a state from the future: time went back (bag loop)
    *reason = "tracking_state_newer_than_frame";
    return false;
  }
  if (!msg->trusted) {
    *reason = "untrusted: " + msg->reason;
    return false;
  }
  if (static_cast<int>(msg->track_misses) >= max_track_misses_) {
    *reason = "track_lost";
    return false;
  }
  TrackState state;
  if (!trackStateFromMsg(*msg, &state, reason)) return false;
  // The odometry at the image stamp: visual odometry may trail the image.
  if (!waitForOdometry(msg->odom_frame, msg->base_frame, header.stamp, msg->odometry_timeout)) {
    *reason = "odometry_missing";
    return false;
  }
  try {
    const Pose base_in_odom =
        fromTransformMsg(tf_buffer_->lookupTransform(msg->odom_frame, msg->base_frame, header.stamp).transform);
    const Pose camera_in_base =
        fromTransformMsg(tf_buffer_->lookupTransform(msg->base_frame, header.frame_id, ros::Time(0)).transform);
    // The odometry a little earlier, for the blur vector (none when it is not in the buffer).
    const double before_dt_s = 1.0 / 30.0;
    Pose before;
    const ros::Time before_stamp = header.stamp - ros::Duration(before_dt_s);
    const bool have_before = tf_buffer_->canTransform(msg->odom_frame, msg->base_frame, before_stamp);
    if (have_before)
      before = fromTransformMsg(tf_buffer_->lookupTransform(msg->odom_frame, msg->base_frame, before_stamp).transform);
    *prediction = predictNodes(state, header.stamp.toSec(), base_in_odom, have_before ? &before : nullptr, before_dt_s,
                               camera_in_base, camera, *node_map_, tracker_params_);
  } catch (const tf2::TransformException& e) {
    *reason = std::string("no_transform: ") + e.what();
    return false;
  }
  if (!prediction->valid) {
    *reason = prediction->reason;
    return false;
  }
  return true;
}

void NodeDetectorNodelet::publishRefused(const sensor_msgs::ImageConstPtr& image, const std::string& reason,
                                         const std::string& kind, const std::string& message, double ms) {
  if (!kind.empty()) {  // empty: an expected transient, already reported by the caller
    // Throttled per kind, so that one problem does not hide another.
    ros::WallTime& last = last_logged_[kind];
    if ((ros::WallTime::now() - last).toSec() > 5.0) {
      NODELET_ERROR("%s", message.c_str());
      last = ros::WallTime::now();
    }
    diagnostics_.refuse(kind, message);
  }
  diagnostics_.frame(ms);
  NodeRegionPtr region(new NodeRegion);
  region->header = image->header;
  region->found = false;
  region->reason = reason;
  region->detail = message;
  image_pub_.publish(image);
  region_pub_.publish(region);
}

void NodeDetectorNodelet::onImage(const sensor_msgs::ImageConstPtr& msg) {
  const Stopwatch total;
  if (guarded(getName(), "image", &diagnostics_, [&]() { image(msg, total); })) return;
  // The later stages still get this frame, refused, so that none of them waits for it.
  guarded(getName(), "image", &diagnostics_, [&]() {
    publishRefused(msg, "internal_error", "", "", total.elapsedMs());
  });
}

// Decoded to a mono8 image with the compressed message's header, then the raw path. A frame that does not
// decode still goes on refused (an empty image of its stamp), so that the later stages never wait for it.
void NodeDetectorNodelet::onCompressedImage(const sensor_msgs::CompressedImageConstPtr& compressed) {
  const Stopwatch total;
  sensor_msgs::ImageConstPtr decoded;
  std::string error;
  const bool ok = guarded(getName(), "compressed_image", &diagnostics_, [&]() {
    decoded = compressedToMono8Image(*compressed, &error, &mono16_bits_);
  });
  if (decoded) {
    onImage(decoded);
    return;
  }
  guarded(getName(), "compressed_image", &diagnostics_, [&]() {
    sensor_msgs::ImagePtr refused(new sensor_msgs::Image);
    refused->header = compressed->header;
    refused->encoding = sensor_msgs::image_encodings::MONO8;
    if (ok)
      publishRefused(refused, "bad_image", "bad_compressed_image",
                     "Compressed image refused: " + error + " (topic " + image_topic_ + "/compressed)",
                     total.elapsedMs());
    else
      publishRefused(refused, "internal_error", "", "", total.elapsedMs());
  });
}

void NodeDetectorNodelet::image(const sensor_msgs::ImageConstPtr& image, const Stopwatch& total) {
  if (time_jump_.jumpedBack(image->header.stamp.toSec())) {
    NODELET_WARN("Image time jumped backwards (bag loop or restarted clock): state reset");
    std::lock_guard<std::mutex> lock(info_mutex_);
    if (latest_info_ && latest_info_->header.stamp > image->header.stamp) latest_info_.reset();
  }
  sensor_msgs::CameraInfoConstPtr info;
  {
    std::lock_guard<std::mutex> lock(info_mutex_);
    info = latest_info_;
  }
  if (first_image_at_.isZero()) first_image_at_ = ros::WallTime::now();
  if (!info && (ros::WallTime::now() - first_image_at_).toSec() < 2.0) {
    // The driver's first camera_info may trail its first image: not yet an error.
    NODELET_WARN_THROTTLE(1.0, "Waiting for camera_info on %s", image_transport::getCameraInfoTopic(image_topic_).c_str());
    publishRefused(image, "bad_calibration", "", "waiting for camera_info", total.elapsedMs());
    return;
  }
  if (!info) {
    publishRefused(image, "bad_calibration", "no_camera_info",
                   "No camera_info received on " + image_transport::getCameraInfoTopic(image_topic_) +
                       ": start the camera driver with its calibration (camera_info_url)",
                   total.elapsedMs());
    return;
  }
  std::string error;
  const CameraModel* camera = camera_cache_.update(*info, &error);
  if (!camera) {
    publishRefused(image, "bad_calibration", "bad_camera_info", error, total.elapsedMs());
    return;
  }
  cv_bridge::CvImageConstPtr holder;
  cv::Mat mono8;
  error = toMono8(image, &holder, &mono8, &mono16_bits_);
  if (!error.empty()) {
    publishRefused(image, "bad_image", "unsupported_encoding", error + " (topic " + image_topic_ + ")",
                   total.elapsedMs());
    return;
  }
  if (mono8.cols != camera->imageSize().width || mono8.rows != camera->imageSize().height) {
    publishRefused(image, "bad_image", "size_mismatch",
                   "Image is " + std::to_string(mono8.cols) + " x " + std::to_string(mono8.rows) +
                       " px but camera_info says " + std::to_string(camera->imageSize().width) + " x " +
                       std::to_string(camera->imageSize().height) +
                       ": the calibration belongs to another resolution (binning, ROI); recalibrate or fix the driver",
                   total.elapsedMs());
    return;
  }
  {
    std::lock_guard<std::mutex> lock(params_mutex_);
    if (params_changed_ || !detector_) {
      detector_.reset(new NodeDetector(model_, pending_params_, reference_image_));
      tracker_params_ = pending_tracker_params_;
      max_track_misses_ = pending_max_track_misses_;
      params_changed_ = false;
    }
  }
  TrackPrediction prediction;
  std::string tracking_reason;
  Stopwatch lap;
  const bool tracked = predict(image->header, *camera, &prediction, &tracking_reason);
  NodeDetectorResult result;
  if (tracked) {
    // The predicted node's window: CodeReader verifies its lattice there, no search.
    result.found = true;
    result.roi = roiFromPrediction(mono8, *prediction.targetNode(), model_, detector_->params(), tracker_params_);
    result.times.push_back({"predict", lap.lapMs()});
  } else {
    const double predict_ms = lap.lapMs();
    result = detector_->detect(mono8, *camera);
    result.times.insert(result.times.begin(), StageTime{"predict", predict_ms});
  }

  NodeRegionPtr region(new NodeRegion);
  region->header = image->header;
  region->camera_info = *info;
  fillRegionMsg(result, region.get());
  region->predicted_node_id = -1;
  region->identity_unconfirmed = prediction.identity_unconfirmed;
  if (tracked) {
    fillPredictionMsg(*prediction.targetNode(), tracker_params_, region.get());
    region->exposure_s = static_cast<float>(prediction.exposure_s);
    fillJointPredictionsMsg(prediction, jointNodeIndices(prediction, mono8.size(), tracker_params_), tracker_params_,
                            region.get());
  } else {
    region->found_by = result.found ? NodeRegion::FOUND_BY_SEARCH : NodeRegion::FOUND_BY_NONE;
    region->tracking_reason = tracking_reason;
  }
  diagnostics_.set("tracking", tracked ? "tracked" : tracking_reason);
  region->image_address = reinterpret_cast<uint64_t>(mono8.data);
  // The later stages pair this image with the region by stamp; for mono8 it is the camera's
  // own message (the same pointer, no copy).
  if (image->encoding == sensor_msgs::image_encodings::MONO8) image_pub_.publish(image);
  else image_pub_.publish(cv_bridge::CvImage(image->header, sensor_msgs::image_encodings::MONO8, mono8).toImageMsg());
  region_pub_.publish(region);
  diagnostics_.ok();
  diagnostics_.frame(total.elapsedMs());
}

}  // namespace ground_node_localization

PLUGINLIB_EXPORT_CLASS(ground_node_localization::NodeDetectorNodelet, nodelet::Nodelet)
