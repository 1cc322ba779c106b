// PoseEstimator: grid, orientation, the four candidates, the odometry fusion and the wearer's pose;
// the package's outputs.
//
// Thin over the core's PoseEstimator (vision) and Localizer (fusion). Pairs ground_node/image with
// ground_node/codes by exact stamp; the vision result then waits in a queue, in stamp order, until
// the odometry (tf odom -> base) at the image stamp has arrived: visual odometry usually lags the
// image by up to one period. The queue is served when tf changes (the tf listener's thread), when
// a frame comes and by the tf timer, which also ends a frame's wait after `odometry_timeout`. Each
// frame then gives one NodeDetection; with a known node the four candidates, chosen first; with a
// chosen, accepted candidate ground_node/pose (and, in map_to_base mode, tf map -> base).
//
// The tf timer (tf_rate) broadcasts the fusion's map -> odom stamped ahead by transform_tolerance
// (amcl style; map_to_odom mode, only while the estimate is trusted) and publishes ground_node/keep_out
// stamped now, the time it describes (interface.md, "The keep-out contract"). It never subscribes
// lazily: it broadcasts tf, which nobody "subscribes" to. Every tf message also feeds the odometry
// stream to the Localizer, which recognises jumps and silences in it.
//
// Every callback runs through guarded(): nothing it throws reaches roscpp (and ends the manager).
#include <cv_bridge/cv_bridge.h>
#include <dynamic_reconfigure/server.h>
#include <geometry_msgs/PolygonStamped.h>
#include <geometry_msgs/PoseArray.h>
#include <geometry_msgs/PoseWithCovarianceStamped.h>
#include <message_filters/subscriber.h>
#include <message_filters/time_synchronizer.h>
#include <nodelet/nodelet.h>
#include <pluginlib/class_list_macros.hpp>
#include <ros/ros.h>
#include <tf2_ros/buffer.h>
#include <tf2_ros/transform_broadcaster.h>
#include <tf2_ros/transform_listener.h>

#include <boost/thread/recursive_mutex.hpp>
#include <atomic>
#include <cmath>
#include <memory>
#include <mutex>

#include "ground_node_localization/CodeReading.h"
#include "ground_node_localization/NodeDetection.h"
#include "ground_node_localization/PoseEstimatorConfig.h"
#include "ground_node_localization/TrackingState.h"
#include "ground_node_localization/exposure_estimator.h"
#include "ground_node_localization/localizer.h"
#include "ground_node_localization/odometry_wait_queue.h"
#include "ground_node_localization/pipeline.h"
#include "ground_node_localization/pose_estimator.h"
#include "ground_node_localization/wearer_pose.h"
#include "callback_guard.h"
#include "nodelet_startup.h"
#include "ros_conversions.h"
#include "stage_diagnostics.h"
#include "stage_params.h"

namespace ground_node_localization {

class PoseEstimatorNodelet : public nodelet::Nodelet {
 public:
  // Inputs, tf callbacks and timers stop first, so that no callback runs while the members go away.
  // The tf listener calls back from a thread of its own: disconnected, then destroyed (which joins
  // that thread), so that a call in flight has ended before anything it uses is gone.
  ~PoseEstimatorNodelet() override {
    shutting_down_ = true;
    if (tf_buffer_) tf_buffer_->_removeTransformsChangedListener(tf_changed_);
    tf_listener_.reset();
    diagnostics_.stop();
    tf_timer_.stop();
    image_sub_.unsubscribe();
    codes_sub_.unsubscribe();
    initial_pose_sub_.shutdown();
  }

 private:
  using Config = PoseEstimatorConfig;
  enum class TfMode { kMapToOdom, kMapToBase, kNone };

  // A frame whose vision part is done, waiting for the odometry at its stamp.
  struct Job {
    NodeDetectionPtr detection;
    PoseResult pose;
    bool localize = false;        // a vision fix: goes through the Localizer
    Pose camera_in_base;
    Stopwatch since_vision;       // time spent waiting counts into pose_total
    double vision_ms = 0.0;
  };

  void onInit() override;
  void onFrame(const sensor_msgs::ImageConstPtr& image, const CodeReadingConstPtr& codes);
  void onReconfigure(Config& config, uint32_t level);
  void onTfTimer(const ros::TimerEvent&);
  void onInitialPose(const geometry_msgs::PoseWithCovarianceStampedConstPtr& msg);
  void onTfChanged();
  void frame(const sensor_msgs::ImageConstPtr& image, const CodeReadingConstPtr& codes);
  void tfTimer();
  void initialPose(const geometry_msgs::PoseWithCovarianceStamped& msg);
  /// Takes the parameters a reconfigure accepted into the Localizer and the queue (frame and timer).
  void applyFusionParams();
  /// Feeds the latest odometry sample to the Localizer; false when there is none.
  bool observeLatestOdometry(Pose* base_in_odom, ros::Time* stamp);
  void serveJobs();
  void leaveQueue(Job& job, bool have_odometry, const Pose& base_in_odom, QueueExit exit);
  void finishJob(Job& job, bool have_odometry, const Pose& base_in_odom);
  /// `have_odometry`: the latest odometry (map_to_odom mode) reads `base_in_odom` at `odom_stamp`.
  void publishKeepOut(bool have_odometry, const Pose& base_in_odom, const ros::Time& odom_stamp);
  void resetState(const std::string& why);
  bool lookup(const std::string& target, const std::string& source, const ros::Time& stamp, Pose* pose,
              std::string* error, ros::Time* found_stamp = nullptr);
  void publishDebugImage(const sensor_msgs::ImageConstPtr& image, const cv::Mat& mono8, const CodeReading& codes,
                         const PoseResult& pose);

  std::unique_ptr<NodeMap> node_map_;
  std::unique_ptr<PoseEstimator> estimator_;  // frame path only
  SurveyUncertainty survey_;                  // frame path only: weighs a fix from several nodes
  bool have_mount_normal_ = false;            // frame path only
  cv::Vec3d mount_normal_;                    // floor normal in the optical frame, from the mount

  std::mutex params_mutex_;
  PoseEstimatorParams pending_params_;
  LocalizerParams pending_localizer_params_;
  double pending_odometry_timeout_s_ = 0.2;
  double pending_max_stamp_ahead_s_ = 0.5;
  int pending_max_queued_frames_ = 30;
  bool params_changed_ = true;          // the estimator (frame path) takes the new parameters
  bool fusion_params_changed_ = false;  // the Localizer and the queue take them
  Config accepted_config_;              // the last config accepted: what a refused reconfigure goes back to
  boost::recursive_mutex config_mutex_;
  std::unique_ptr<dynamic_reconfigure::Server<Config>> reconfigure_server_;

  std::string map_frame_, odom_frame_, base_frame_;
  TfMode tf_mode_ = TfMode::kMapToOdom;
  double tf_rate_hz_ = 30.0;
  double transform_tolerance_s_ = 0.1;

  CameraModelCache camera_cache_;  // frame path only
  TimeJumpDetector time_jump_;     // frame path only
  std::unique_ptr<tf2_ros::Buffer> tf_buffer_;
  std::unique_ptr<tf2_ros::TransformListener> tf_listener_;
  boost::signals2::connection tf_changed_;
  tf2_ros::TransformBroadcaster tf_broadcaster_;

  // The frames waiting for odometry (the queue's lock before state_mutex_) and the fusion state.
  OdometryWaitQueue<Job> queue_{30, 0.2};
  std::string odometry_error_;  // serve() only (under the queue's lock): why the odometry was not there
  std::atomic<double> max_stamp_ahead_s_{0.5};
  // A frame's state change and its messages go out as one: keep_out never shows a state (say, the
  // start confirmed) before the NodeDetection that caused it. Taken before state_mutex_.
  std::mutex publication_mutex_;
  std::mutex state_mutex_;
  std::unique_ptr<Localizer> localizer_;
  ExposureEstimator exposure_;  // under state_mutex_: the exposure the smeared-sticker fits measured
  ros::Timer tf_timer_;

  message_filters::Subscriber<sensor_msgs::Image> image_sub_;
  message_filters::Subscriber<CodeReading> codes_sub_;
  std::unique_ptr<message_filters::TimeSynchronizer<sensor_msgs::Image, CodeReading>> sync_;
  ros::Subscriber initial_pose_sub_;
  ros::Publisher pose_pub_, candidates_pub_, detections_pub_, debug_pub_, keep_out_pub_, tracking_pub_;

  long frames_with_node_ = 0, fixes_ = 0;  // finishJob only (under the queue's lock)
  unsigned track_misses_ = 0;             // finishJob only: consecutive tracked frames without a pose
  std::atomic<double> odometry_timeout_s_{0.2};  // for NodeDetector's wait (tracking state)
  ros::Time last_observed_odometry_;      // under state_mutex_
  bool keep_out_valid_ = false;           // tf timer only
  std::atomic<bool> shutting_down_{false};
  StageDiagnostics diagnostics_;
};

void PoseEstimatorNodelet::onInit() {
  ros::NodeHandle& nh = getNodeHandle();
  ros::NodeHandle& pnh = getPrivateNodeHandle();
  node_map_.reset(new NodeMap(loadNodeMapParam(pnh, getName())));
  pnh.param("map_frame", map_frame_, std::string());
  if (map_frame_.empty()) map_frame_ = node_map_->frameId();
  pnh.param("odom_frame", odom_frame_, std::string("odom"));
  pnh.param("base_frame", base_frame_, std::string("vest"));
  std::string mode;
  pnh.param("tf_mode", mode, std::string("map_to_odom"));
  if (mode == "map_to_odom") tf_mode_ = TfMode::kMapToOdom;
  else if (mode == "map_to_base") tf_mode_ = TfMode::kMapToBase;
  else if (mode == "none") tf_mode_ = TfMode::kNone;
  else {
    NODELET_FATAL("Parameter ~tf_mode = '%s': must be map_to_odom, map_to_base or none", mode.c_str());
    throw std::runtime_error("invalid ~tf_mode");
  }
  pnh.param("tf_rate", tf_rate_hz_, tf_rate_hz_);
  pnh.param("transform_tolerance", transform_tolerance_s_, transform_tolerance_s_);
  if (!(tf_rate_hz_ > 0 && tf_rate_hz_ <= 1000) || !(transform_tolerance_s_ >= 0 && transform_tolerance_s_ <= 10)) {
    NODELET_FATAL("Parameter out of range: tf_rate = %g (0, 1000] Hz, transform_tolerance = %g [0, 10] s",
                  tf_rate_hz_, transform_tolerance_s_);
    throw std::runtime_error("invalid tf parameters");
  }
  if (map_frame_ == odom_frame_ || odom_frame_ == base_frame_ || map_frame_ == base_frame_) {
    NODELET_FATAL("map_frame '%s', odom_frame '%s' and base_frame '%s' must differ", map_frame_.c_str(),
                  odom_frame_.c_str(), base_frame_.c_str());
    throw std::runtime_error("frames must differ");
  }

  const Config config = startupConfig<Config>(pnh, getName(), "cfg/PoseEstimator.cfg");
  pending_params_ = toParams(config);
  LocalizerParams localizer_params = localizerParams(config);
  // A known start: "the first node seen is this one", optionally with the wearer's heading then.
  int start_node = -1;
  double start_yaw_deg = std::nan("");
  pnh.param("start_node", start_node, start_node);
  pnh.param("start_yaw_deg", start_yaw_deg, start_yaw_deg);
  if (start_node >= 0) {
    if (!node_map_->find(start_node)) {
      NODELET_FATAL("Parameter ~start_node = %d: no such node in the node map", start_node);
      throw std::runtime_error("unknown ~start_node");
    }
    localizer_params.start_node_id = start_node;
    localizer_params.start_yaw_known = std::isfinite(start_yaw_deg);
    if (localizer_params.start_yaw_known) localizer_params.start_yaw_rad = start_yaw_deg * M_PI / 180.0;
  }
  // The fusion's parameters come from the same config; startupConfig checked only PoseEstimatorParams.
  requireValid(localizer_params.validate(), getName(), "cfg/PoseEstimator.cfg");
  pending_localizer_params_ = localizer_params;
  accepted_config_ = config;
  pending_odometry_timeout_s_ = config.odometry_timeout;
  max_stamp_ahead_s_ = pending_max_stamp_ahead_s_ = config.max_stamp_ahead;
  pending_max_queued_frames_ = config.max_queued_frames;
  queue_.setLimits(static_cast<std::size_t>(config.max_queued_frames), config.odometry_timeout);
  odometry_timeout_s_ = config.odometry_timeout;
  localizer_.reset(new Localizer(*node_map_, localizer_params));
  reconfigure_server_.reset(new dynamic_reconfigure::Server<Config>(config_mutex_, pnh));
  reconfigure_server_->setCallback(
      boost::bind(&PoseEstimatorNodelet::onReconfigure, this, boost::placeholders::_1, boost::placeholders::_2));

  tf_buffer_.reset(new tf2_ros::Buffer(ros::Duration(30.0)));
  tf_listener_.reset(new tf2_ros::TransformListener(*tf_buffer_, nh));

  diagnostics_.start(nh, pnh, getName(), "pose estimation");
  diagnostics_.set("age of the last absolute fix (s)", "never");

  pose_pub_ = nh.advertise<geometry_msgs::PoseWithCovarianceStamped>("ground_node/pose", 10);
  candidates_pub_ = nh.advertise<geometry_msgs::PoseArray>("ground_node/pose_candidates", 10);
  detections_pub_ = nh.advertise<NodeDetection>("ground_node/detections", 10);
  tracking_pub_ = nh.advertise<TrackingState>("ground_node/tracking_state", 2);
  debug_pub_ = nh.advertise<sensor_msgs::Image>("ground_node/debug_image", 2);
  keep_out_pub_ = nh.advertise<geometry_msgs::PolygonStamped>("ground_node/keep_out", 5);
  tf_timer_ = nh.createTimer(ros::Duration(1.0 / tf_rate_hz_), &PoseEstimatorNodelet::onTfTimer, this);
  initial_pose_sub_ = nh.subscribe("initialpose", 2, &PoseEstimatorNodelet::onInitialPose, this);
  // Frames waiting for odometry are served as soon as tf has it (called without tf's lock held).
  tf_changed_ = tf_buffer_->_addTransformsChangedListener(boost::bind(&PoseEstimatorNodelet::onTfChanged, this));

  sync_.reset(new message_filters::TimeSynchronizer<sensor_msgs::Image, CodeReading>(10));
  sync_->connectInput(image_sub_, codes_sub_);
  sync_->registerCallback(
      boost::bind(&PoseEstimatorNodelet::onFrame, this, boost::placeholders::_1, boost::placeholders::_2));
  image_sub_.subscribe(nh, "ground_node/image", 5);
  codes_sub_.subscribe(nh, "ground_node/codes", 5);
  NODELET_INFO("PoseEstimator: %zu nodes, frames %s / %s / %s, tf_mode %s%s", node_map_->size(), map_frame_.c_str(),
               odom_frame_.c_str(), base_frame_.c_str(), mode.c_str(),
               start_node >= 0 ? (", start node " + std::to_string(start_node)).c_str() : "");
}

// A refused config goes back to the last accepted one: dynamic_reconfigure stores and advertises the
// config as this callback leaves it.
void PoseEstimatorNodelet::onReconfigure(Config& config, uint32_t) {
  std::lock_guard<std::mutex> lock(params_mutex_);
  acceptOrRestore(getName(), &diagnostics_, config, &accepted_config_, [&]() {
    const PoseEstimatorParams params = toParams(config);
    if (!acceptReconfigure(params, getName())) return false;
    LocalizerParams localizer_params = localizerParams(config);
    localizer_params.start_node_id = pending_localizer_params_.start_node_id;
    localizer_params.start_yaw_known = pending_localizer_params_.start_yaw_known;
    localizer_params.start_yaw_rad = pending_localizer_params_.start_yaw_rad;
    const std::string error = localizer_params.validate();
    if (!error.empty()) {
      NODELET_ERROR("%s: reconfigure refused: %s", getName().c_str(), error.c_str());
      return false;
    }
    pending_params_ = params;
    pending_localizer_params_ = localizer_params;
    pending_odometry_timeout_s_ = config.odometry_timeout;
    pending_max_stamp_ahead_s_ = config.max_stamp_ahead;
    pending_max_queued_frames_ = config.max_queued_frames;
    params_changed_ = fusion_params_changed_ = true;
    return true;
  });
}

void PoseEstimatorNodelet::applyFusionParams() {
  std::lock_guard<std::mutex> lock(params_mutex_);
  if (!fusion_params_changed_) return;
  queue_.setLimits(static_cast<std::size_t>(pending_max_queued_frames_), pending_odometry_timeout_s_);
  odometry_timeout_s_ = pending_odometry_timeout_s_;
  max_stamp_ahead_s_ = pending_max_stamp_ahead_s_;
  std::lock_guard<std::mutex> state_lock(state_mutex_);
  localizer_->setParams(pending_localizer_params_);
  fusion_params_changed_ = false;
}

void PoseEstimatorNodelet::resetState(const std::string& why) {
  NODELET_WARN("%s: state reset (tf buffer cleared, fusion restarted: no pose until the next fix)", why.c_str());
  tf_buffer_->clear();
  queue_.clear([this](Job& job, bool, const Pose&, QueueExit) {
    job.detection->reason = "time_jumped_back";
    job.detection->has_node = false;
    detections_pub_.publish(job.detection);
  });
  std::lock_guard<std::mutex> lock(state_mutex_);
  localizer_->reset();
  exposure_.reset();
}

bool PoseEstimatorNodelet::lookup(const std::string& target, const std::string& source, const ros::Time& stamp,
                                  Pose* pose, std::string* error, ros::Time* found_stamp) {
  try {
    const geometry_msgs::TransformStamped t = tf_buffer_->lookupTransform(target, source, stamp);
    *pose = fromTransformMsg(t.transform);
    if (found_stamp) *found_stamp = t.header.stamp;
    return true;
  } catch (const tf2::TransformException& e) {
    *error = e.what();
    return false;
  }
}

void PoseEstimatorNodelet::onInitialPose(const geometry_msgs::PoseWithCovarianceStampedConstPtr& msg) {
  guarded(getName(), "initialpose", &diagnostics_, [&]() { initialPose(*msg); });
}

namespace {

// An initial pose that is not a pose (NaN, a quaternion far from unit length, a covariance that is
// not positive semi-definite) is refused: taken, it would put NaN on /tf.
std::string initialPoseProblem(const geometry_msgs::PoseWithCovarianceStamped& msg) {
  const geometry_msgs::Pose& p = msg.pose.pose;
  const double values[7] = {p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
                            p.orientation.z, p.orientation.w};
  for (double v : values)
    if (!std::isfinite(v)) return "a position or orientation value is not finite";
  for (double v : msg.pose.covariance)
    if (!std::isfinite(v)) return "a covariance value is not finite";
  const double norm = std::sqrt(values[3] * values[3] + values[4] * values[4] + values[5] * values[5] +
                                values[6] * values[6]);
  if (std::fabs(norm - 1.0) > 1e-3) return "the orientation quaternion has length " + std::to_string(norm) + ", not 1";
  cv::Matx66d full;
  for (int i = 0; i < 36; ++i) full(i / 6, i % 6) = msg.pose.covariance[i];
  const cv::Matx33d planar = planarBlock(full);
  if (cv::norm(planar - planar.t(), cv::NORM_INF) > 1e-9 * (1.0 + cv::norm(planar, cv::NORM_INF)))
    return "the x, y, yaw covariance is not symmetric";
  cv::Vec3d eigenvalues;
  cv::eigen(planar, eigenvalues);
  if (eigenvalues[2] < -1e-12) return "the x, y, yaw covariance is not positive semi-definite";
  return "";
}

}  // namespace

void PoseEstimatorNodelet::initialPose(const geometry_msgs::PoseWithCovarianceStamped& msg) {
  const std::string frame = msg.header.frame_id.empty() ? map_frame_ : msg.header.frame_id;
  if (frame != map_frame_) {
    NODELET_ERROR_THROTTLE(5.0, "initialpose in frame '%s' ignored: give it in '%s'", frame.c_str(), map_frame_.c_str());
    diagnostics_.refuse("initialpose_frame", "initialpose not in " + map_frame_);
    return;
  }
  const std::string problem = initialPoseProblem(msg);
  if (!problem.empty()) {
    const std::string message = "initialpose refused: " + problem + "; the state is unchanged";
    NODELET_ERROR_THROTTLE(5.0, "%s", message.c_str());
    diagnostics_.refuse("bad_initialpose", message);
    return;
  }
  const Pose base_in_map = fromPoseMsg(msg.pose.pose);
  cv::Matx66d full;
  for (int i = 0; i < 36; ++i) full(i / 6, i % 6) = msg.pose.covariance[i];
  cv::Matx33d covariance = planarBlock(full);
  // rviz sends 0.25 m^2 and (pi/12)^2: honest for a click. A zero covariance would be overconfident.
  for (int i = 0; i < 3; ++i)
    if (!(covariance(i, i) > 0)) covariance(i, i) = i < 2 ? 0.25 : std::pow(M_PI / 12, 2);
  Pose base_in_odom;
  std::string error;
  ros::Time odom_stamp;
  const bool have_odometry =
      tf_mode_ == TfMode::kMapToOdom && lookup(odom_frame_, base_frame_, ros::Time(0), &base_in_odom, &error, &odom_stamp);
  if (!have_odometry) {
    NODELET_WARN("initialpose needs odometry (%s -> %s) to carry it forward; ignored", odom_frame_.c_str(),
                 base_frame_.c_str());
    return;
  }
  std::lock_guard<std::mutex> lock(state_mutex_);
  localizer_->setInitialPose(odom_stamp.toSec(), Pose2D::fromPose(base_in_map), covariance, base_in_odom);
  NODELET_INFO("initialpose: wearer at (%.2f, %.2f) m, heading %.1f deg in %s", base_in_map.translation[0],
               base_in_map.translation[1], Pose2D::fromPose(base_in_map).yaw * 180 / M_PI, map_frame_.c_str());
}

bool PoseEstimatorNodelet::observeLatestOdometry(Pose* base_in_odom, ros::Time* stamp) {
  if (tf_mode_ != TfMode::kMapToOdom) return false;
  std::string error;
  if (!lookup(odom_frame_, base_frame_, ros::Time(0), base_in_odom, &error, stamp)) return false;
  std::lock_guard<std::mutex> lock(state_mutex_);
  if (*stamp > last_observed_odometry_ || *stamp + ros::Duration(1.0) < last_observed_odometry_) {
    localizer_->observeOdometry(stamp->toSec(), *base_in_odom);
    last_observed_odometry_ = *stamp;
  }
  return true;
}

// The tf listener's thread, on every tf message: the odometry stream sample by sample (a jump or a
// silence shows between two samples), then the frames waiting for it.
void PoseEstimatorNodelet::onTfChanged() {
  if (shutting_down_) return;
  guarded(getName(), "tf", &diagnostics_, [&]() {
    Pose base_in_odom;
    ros::Time stamp;
    observeLatestOdometry(&base_in_odom, &stamp);
    serveJobs();
  });
}

void PoseEstimatorNodelet::onTfTimer(const ros::TimerEvent&) {
  if (shutting_down_) return;
  guarded(getName(), "tf_timer", &diagnostics_, [&]() { tfTimer(); });
}

void PoseEstimatorNodelet::tfTimer() {
  applyFusionParams();  // fusion parameters apply here too: keep_out must not wait for a frame
  serveJobs();          // ends the waits that timed out
  Pose base_in_odom;
  ros::Time odom_stamp;
  const bool have_odometry = observeLatestOdometry(&base_in_odom, &odom_stamp);
  publishKeepOut(have_odometry, base_in_odom, odom_stamp);
  if (tf_mode_ != TfMode::kMapToOdom) return;
  Pose map_to_odom;
  {
    std::lock_guard<std::mutex> lock(state_mutex_);
    if (!localizer_->mapToOdom(&map_to_odom)) return;  // nothing trusted: no correction
  }
  const geometry_msgs::Pose p = toPoseMsg(map_to_odom);
  geometry_msgs::TransformStamped t;
  t.transform.translation.x = p.position.x;
  t.transform.translation.y = p.position.y;
  t.transform.translation.z = p.position.z;
  t.transform.rotation = p.orientation;
  // amcl style: stamped ahead so that tf never sees a repeated stamp and lookups at "now" succeed.
  t.header.stamp = ros::Time::now() + ros::Duration(transform_tolerance_s_);
  t.header.frame_id = map_frame_;
  t.child_frame_id = odom_frame_;
  tf_broadcaster_.sendTransform(t);
}

void PoseEstimatorNodelet::publishKeepOut(bool have_odometry, const Pose& base_in_odom, const ros::Time& odom_stamp) {
  std::lock_guard<std::mutex> publication_lock(publication_mutex_);
  geometry_msgs::PolygonStamped msg;
  msg.header.frame_id = map_frame_;
  // The zone describes now: the latest odometry carried to now by the speed bound (keep-out contract).
  msg.header.stamp = ros::Time::now();
  KeepOutCircle zone;
  {
    std::lock_guard<std::mutex> lock(state_mutex_);
    zone = localizer_->keepOut(msg.header.stamp.toSec(), have_odometry, odom_stamp.toSec(), base_in_odom);
  }
  for (const cv::Point2d& p : zone.polygon) {
    geometry_msgs::Point32 point;
    point.x = static_cast<float>(p.x);
    point.y = static_cast<float>(p.y);
    point.z = static_cast<float>(node_map_->floorHeight());
    msg.polygon.points.push_back(point);
  }
  keep_out_pub_.publish(msg);
  char sigma[32];
  std::snprintf(sigma, sizeof(sigma), "%.3f", zone.sigma_m);
  diagnostics_.set("position sigma (m)", sigma);
  diagnostics_.set("keep_out", zone.valid ? "valid" : "empty: " + zone.reason);
  // interface.md: an empty zone is an ERROR, so that nobody mistakes "no zone" for "no wearer"; the
  // report goes out at once when the zone empties, not at the next 1 s report.
  const bool began = diagnostics_.setStandingError(
      zone.valid ? "" : "keep_out empty: " + zone.reason + " (position sigma " + sigma + " m); the planner gets no zone for this wearer");
  if (began || (zone.valid != keep_out_valid_)) diagnostics_.publishNow();
  keep_out_valid_ = zone.valid;
}

void PoseEstimatorNodelet::onFrame(const sensor_msgs::ImageConstPtr& image, const CodeReadingConstPtr& codes) {
  if (shutting_down_) return;
  const bool done = guarded(getName(), "frame", &diagnostics_, [&]() { frame(image, codes); });
  if (!done) {
    // Still one NodeDetection per frame, saying it was refused.
    guarded(getName(), "frame", &diagnostics_, [&]() {
      NodeDetectionPtr detection(new NodeDetection);
      detection->header = image->header;
      detection->node_id = -1;
      detection->reason = "internal_error";
      detections_pub_.publish(detection);
    });
  }
}

void PoseEstimatorNodelet::frame(const sensor_msgs::ImageConstPtr& image, const CodeReadingConstPtr& codes) {
  Stopwatch total;
  applyFusionParams();
  const double max_stamp_ahead_s = max_stamp_ahead_s_;
  // A frame stamped ahead of the clock (a camera clock running fast, a glitch) is refused before it
  // can look like time going back to the frames after it; the fusion is not reset for it.
  const double ahead_s = (image->header.stamp - ros::Time::now()).toSec();
  if (ahead_s > max_stamp_ahead_s) {
    char message[256];
    std::snprintf(message, sizeof(message),
                  "Image stamped %.3f s ahead of the ROS clock (max_stamp_ahead %.3f s): refused; check the camera "
                  "driver's clock (and use_sim_time)", ahead_s, max_stamp_ahead_s);
    NODELET_ERROR_THROTTLE(5.0, "%s", message);
    diagnostics_.refuse("stamp_ahead_of_clock", message);
    NodeDetectionPtr detection(new NodeDetection);
    detection->header = image->header;
    detection->node_id = -1;
    detection->reason = "stamp_ahead_of_clock";
    detections_pub_.publish(detection);
    diagnostics_.frame(total.elapsedMs());
    return;
  }
  if (time_jump_.jumpedBack(image->header.stamp.toSec())) resetState("Image time jumped backwards");
  // The flip prior expects the floor normal as the real mount sees it: from tf once it is there.
  Pose camera_in_base;
  std::string mount_error;
  const bool have_mount = lookup(base_frame_, image->header.frame_id, ros::Time(0), &camera_in_base, &mount_error);
  if (have_mount && !have_mount_normal_) {
    mount_normal_ = camera_in_base.rotation.t() * cv::Vec3d(0, 0, 1);  // base +z, standing, in the optical frame
    have_mount_normal_ = true;
    estimator_.reset();
  }
  {
    std::lock_guard<std::mutex> lock(params_mutex_);
    if (params_changed_ || !estimator_) {
      PoseEstimatorParams params = pending_params_;
      if (have_mount_normal_) params.floor_normal_in_camera = mount_normal_;
      estimator_.reset(new PoseEstimator(node_map_->model(), node_map_.get(), params));
      survey_ = pending_localizer_params_.survey;
      params_changed_ = false;
    }
  }
  Job job;
  job.detection.reset(new NodeDetection);
  NodeDetection& detection = *job.detection;
  detection.header = image->header;
  detection.node_id = -1;
  detection.focus_measure = codes->region.focus_measure;
  detection.sharp = codes->region.sharp;
  detection.stage_names = codes->region.stage_names;
  detection.stage_ms = codes->region.stage_ms;
  detection.found_by = codes->region.found_by;
  detection.predicted_node_id = static_cast<int32_t>(codes->region.predicted_node_id);
  detection.tracking_reason = codes->region.tracking_reason;
  detection.stage_names.insert(detection.stage_names.end(), codes->stage_names.begin(), codes->stage_names.end());
  detection.stage_ms.insert(detection.stage_ms.end(), codes->stage_ms.begin(), codes->stage_ms.end());
  for (const Code& c : codes->codes) (c.accepted ? detection.payloads : detection.rejected_payloads).push_back(c.payload);
  // A tracked frame's smeared sticker, fitted: its smear measures the exposure (NodeDetector's
  // learn_exposure predicts the next frames' blur with it).
  if (codes->grid_found && codes->grid_by_blur_model && codes->region.found_by == NodeRegion::FOUND_BY_TRACKING) {
    double measured_s = 0.0;
    {
      std::lock_guard<std::mutex> lock(state_mutex_);
      exposure_.observe(codes->region.exposure_s, codes->grid_smear_factor);
      measured_s = exposure_.exposureS();
    }
    char text[64];
    std::snprintf(text, sizeof(text), "%.2f", measured_s * 1e3);
    diagnostics_.set("exposure measured by the smear (ms)", text);
  }

  // Every frame goes through the queue, so that detections leave in stamp order.
  auto enqueue = [&](const std::string& reason) {
    detection.has_node = job.localize;
    detection.reason = reason;
    job.vision_ms = total.elapsedMs();
    job.since_vision = Stopwatch();
    const double stamp_s = job.detection->header.stamp.toSec();
    const bool needs_odometry = job.localize && tf_mode_ == TfMode::kMapToOdom;
    queue_.push(std::move(job), stamp_s, needs_odometry,
                [this](Job& j, bool have, const Pose& odom, QueueExit exit) { leaveQueue(j, have, odom, exit); });
    const std::size_t waiting = queue_.size();
    diagnostics_.set("frames waiting for odometry", std::to_string(waiting));
    serveJobs();
  };

  if (!codes->region.found) {
    // A refused frame is forwarded as it came (malformed, perhaps): only a valid mono8 one is drawn.
    cv_bridge::CvImageConstPtr holder;
    cv::Mat mono8;
    if (debug_pub_.getNumSubscribers() > 0 && image->encoding == sensor_msgs::image_encodings::MONO8 &&
        codes->region.reason != "bad_image" && toMono8(image, &holder, &mono8).empty())
      publishDebugImage(image, mono8, *codes, PoseResult());
    return enqueue(codes->region.reason.empty() ? "no_node" : codes->region.reason);
  }
  std::string error;
  const CameraModel* camera = camera_cache_.update(codes->region.camera_info, &error);
  if (!camera) {
    diagnostics_.refuse("bad_camera_info", error);
    return enqueue("bad_calibration");
  }
  cv_bridge::CvImageConstPtr holder;  // mono8 from NodeDetector: the same buffer, no copy
  cv::Mat mono8;
  const std::string image_error = toMono8(image, &holder, &mono8);
  if (!image_error.empty()) {
    diagnostics_.refuse("bad_image", image_error);
    return enqueue("bad_image");
  }
  const CodeReadResult code_result = codesFromMsg(*codes);
  const NodeGrid grid = gridFromMsg(*codes);  // CodeReader found it
  // Several nodes in view: the other predicted nodes CodeReader verified go into one PnP.
  std::vector<OtherNodeGrid> others;
  std::string joint_error;
  if (!jointGridsFromMsg(*codes, &others, &joint_error)) {
    NODELET_ERROR_THROTTLE(5.0, "%s: %s; the frame is solved from its target node alone", getName().c_str(),
                           joint_error.c_str());
    diagnostics_.refuse("bad_joint_grids", joint_error);
    others.clear();
  }
  job.pose = others.empty() || codes->region.found_by != NodeRegion::FOUND_BY_TRACKING
                 ? estimator_->estimate(mono8, *camera, grid, &code_result)
                 : estimator_->estimateJoint(mono8, *camera, grid, codes->region.predicted_node_id, others, survey_,
                                             &code_result);
  const PoseResult& pose = job.pose;
  appendTimes(pose.times, &detection.stage_names, &detection.stage_ms);
  detection.payloads.clear();
  detection.rejected_payloads.clear();
  for (const DecodedCode& c : pose.accepted_codes) detection.payloads.push_back(c.payload);
  for (const DecodedCode& c : pose.refused_codes) detection.rejected_payloads.push_back(c.payload);
  if (debug_pub_.getNumSubscribers() > 0) publishDebugImage(image, mono8, *codes, pose);
  if (!pose.fix) return enqueue(pose.reason == FailureReason::kNone ? "no_fix" : reasonName(pose.reason));

  for (const cv::Point2f& p : pose.image_points) {
    geometry_msgs::Point point;
    point.x = p.x, point.y = p.y, point.z = 0.0;
    detection.image_points.push_back(point);
  }
  detection.reprojection_error_px = pose.reprojection_error_px;
  detection.cells_used = static_cast<uint8_t>(pose.cellsUsed());
  detection.joint_node_ids.assign(pose.joint_node_ids.begin(), pose.joint_node_ids.end());
  detection.candidate_margin = pose.candidate_margin;
  detection.oriented_by = static_cast<uint8_t>(pose.oriented_by);  // same numbering as NodeDetection
  detection.node_id = pose.node_id;
  detection.identified_by =
      pose.identified_by == IdentificationSource::kDecoded ? NodeDetection::IDENTIFIED_DECODED : NodeDetection::IDENTIFIED_NONE;
  if (!have_mount) {
    const std::string message = "No mount transform " + base_frame_ + " -> " + image->header.frame_id + " (" +
                                mount_error + "): publish the calibrated camera mount on /tf_static";
    NODELET_ERROR_THROTTLE(5.0, "%s", message.c_str());
    diagnostics_.refuse("missing_mount_transform", message);
    job.localize = false;
    detection.has_node = true;
    return enqueue("no_mount_transform");
  }
  job.localize = true;
  job.camera_in_base = camera_in_base;
  enqueue("");
}

void PoseEstimatorNodelet::serveJobs() {
  queue_.serve(
      [this](double stamp_s) {
        OdometryLookup out;
        ros::Time stamp;
        stamp.fromSec(stamp_s);
        if (lookup(odom_frame_, base_frame_, stamp, &out.base_in_odom, &odometry_error_)) {
          // The sample that made this lookup possible may have ended a silence the Localizer has not seen
          // yet (tf's thread inserts before it calls onTfChanged): seen now, the frame's interpolated
          // odometry counts as none (Localizer::process).
          Pose latest;
          ros::Time latest_stamp;
          observeLatestOdometry(&latest, &latest_stamp);
          out.state = OdometryLookup::kAvailable;
          return out;
        }
        Pose latest;
        ros::Time latest_stamp;
        std::string ignored;
        const bool odometry_runs = lookup(odom_frame_, base_frame_, ros::Time(0), &latest, &ignored, &latest_stamp);
        out.state = odometry_runs && latest_stamp < stamp ? OdometryLookup::kPending : OdometryLookup::kUnavailable;
        return out;
      },
      [this](Job& job, bool have, const Pose& odom, QueueExit exit) { leaveQueue(job, have, odom, exit); });
}

// Under the queue's lock.
void PoseEstimatorNodelet::leaveQueue(Job& job, bool have_odometry, const Pose& base_in_odom, QueueExit exit) {
  if (exit == QueueExit::kOverflow) diagnostics_.total("frames that stopped waiting for odometry: queue full");
  if (job.localize && tf_mode_ == TfMode::kMapToOdom && !have_odometry) {
    const std::string message = "No odometry " + odom_frame_ + " -> " + base_frame_ + " at the image stamp (" +
                                queueExitName(exit) + ": " + odometry_error_ +
                                "): is the visual odometry running? (tf_mode:=map_to_base without it)";
    NODELET_ERROR_THROTTLE(5.0, "%s", message.c_str());
    diagnostics_.refuse("missing_odometry", message);
  }
  finishJob(job, have_odometry, base_in_odom);
}

// Under the queue's lock.
void PoseEstimatorNodelet::finishJob(Job& job, bool have_odometry, const Pose& base_in_odom) {
  std::lock_guard<std::mutex> publication_lock(publication_mutex_);
  NodeDetection& detection = *job.detection;
  bool pose_published = false;
  auto publish = [&]() {
    // The state the next frame is predicted from, before this frame's detection (interface: frame k
    // uses the state after the last published NodeDetection).
    // A tracked node at the border with too few of its cells in view (node_at_border: one entering the
    // view, often tried a frame early from the search's reach) says nothing against the prediction.
    if (detection.found_by == NodeDetection::FOUND_BY_TRACKING)
      track_misses_ = pose_published ? 0 : detection.reason == "node_at_border" ? track_misses_ : track_misses_ + 1;
    else
      track_misses_ = 0;
    TrackingStatePtr tracking(new TrackingState);
    tracking->header.stamp = detection.header.stamp;
    tracking->header.frame_id = map_frame_;
    {
      std::lock_guard<std::mutex> lock(state_mutex_);
      TrackState state = localizer_->trackState(detection.header.stamp.toSec());
      state.measured_exposure_s = exposure_.exposureS();
      fillTrackingStateMsg(state, tracking.get());
    }
    if (tf_mode_ != TfMode::kMapToOdom) {  // the prediction carries the estimate with the odometry
      tracking->trusted = false;
      tracking->reason = "no_odometry_mode";
    }
    tracking->odometry_timeout = odometry_timeout_s_;
    tracking->track_misses = track_misses_;
    tracking->odom_frame = odom_frame_;
    tracking->base_frame = base_frame_;
    tracking_pub_.publish(tracking);
    detection.stage_names.push_back("pose_total");
    detection.stage_ms.push_back(static_cast<float>(job.vision_ms));
    detection.stage_names.push_back("odometry_wait");
    detection.stage_ms.push_back(static_cast<float>(job.since_vision.elapsedMs()));
    detections_pub_.publish(job.detection);
    diagnostics_.frame(job.vision_ms);
    diagnostics_.set("fixes", std::to_string(fixes_));
    diagnostics_.set("frames with a node", std::to_string(frames_with_node_));
  };
  if (!job.localize) return publish();
  ++frames_with_node_;
  const ros::Time stamp = detection.header.stamp;
  LocalizerResult result;
  {
    std::lock_guard<std::mutex> lock(state_mutex_);
    result = localizer_->process({stamp.toSec(), &job.pose, job.camera_in_base, have_odometry, base_in_odom});
  }
  detection.node_id = result.node_id;
  detection.identified_by = static_cast<uint8_t>(result.identified_by);  // same numbering as NodeDetection
  if (!result.candidates.empty() || result.reason.empty())
    detection.oriented_by = static_cast<uint8_t>(result.oriented_by);
  detection.candidate_margin = static_cast<float>(result.candidate_margin);
  detection.projection_error_m = static_cast<float>(result.projection_error_m);
  detection.reason = result.reason;
  if (result.disagreement) {
    diagnostics_.total("decoded ids contradicted by odometry");
    diagnostics_.setWarning("a decoded id disagreed with the odometry prediction (misread or planted sticker?)");
  }
  if (result.orientation_conflict) diagnostics_.total("orientations contradicted by odometry");
  if (result.tilt_prior_used) diagnostics_.count("fixes conditioned on the odometry's tilt");
  if (result.reason == "tilt_disagrees_with_odometry") {
    diagnostics_.total("fixes refused: tilt disagrees with odometry");
    NODELET_WARN_THROTTLE(10.0,
                          "a fix's tilt disagrees with the odometry's roll and pitch by more than "
                          "tilt_prior_max_sigmas: a planar flip of a few cells, or %s is not level (if so, set "
                          "use_tilt_prior false)",
                          odom_frame_.c_str());
  }
  if (result.fused && result.verdict == FixVerdict::kDoubtful) diagnostics_.total("fixes held back as doubtful");
  if (result.fused && result.verdict == FixVerdict::kRecovered) diagnostics_.total("fusion restarts");
  if (result.identified_by == NodeSource::kProjected) diagnostics_.count("identified by projection");
  if (!result.identification_detail.empty()) diagnostics_.set("last projection failure", result.identification_detail);

  if (!result.candidates.empty()) {
    geometry_msgs::PoseArray candidates;
    candidates.header.stamp = stamp;
    candidates.header.frame_id = map_frame_;
    for (const Pose& p : result.candidates) candidates.poses.push_back(toPoseMsg(p));
    candidates_pub_.publish(candidates);
  }
  if (!result.reason.empty()) return publish();

  geometry_msgs::PoseWithCovarianceStamped out;
  out.header.stamp = stamp;
  out.header.frame_id = map_frame_;
  out.pose.pose = toPoseMsg(result.base_in_map);
  for (int r = 0; r < 6; ++r)
    for (int c = 0; c < 6; ++c) out.pose.covariance[6 * r + c] = result.covariance(r, c);

  // An unconfirmed start's pose goes out (publish_unconfirmed_start), its tf does not: tf users get no pose
  // before keep_out has a zone.
  if (!result.trusted) diagnostics_.count("poses of an unconfirmed start");
  if (tf_mode_ == TfMode::kMapToBase && result.trusted) {
    if (tf_buffer_->canTransform(odom_frame_, base_frame_, ros::Time(0))) {
      const std::string message = "tf_mode map_to_base refused: " + odom_frame_ + " -> " + base_frame_ +
                                  " exists (odometry runs), so " + base_frame_ +
                                  " would get two parents; use tf_mode:=map_to_odom";
      NODELET_ERROR_THROTTLE(5.0, "%s", message.c_str());
      diagnostics_.refuse("map_to_base_with_odometry", message);
    } else {
      geometry_msgs::TransformStamped t;
      t.header = out.header;
      t.child_frame_id = base_frame_;
      t.transform.translation.x = out.pose.pose.position.x;
      t.transform.translation.y = out.pose.pose.position.y;
      t.transform.translation.z = out.pose.pose.position.z;
      t.transform.rotation = out.pose.pose.orientation;
      tf_broadcaster_.sendTransform(t);
    }
  }
  pose_pub_.publish(out);
  pose_published = true;
  ++fixes_;
  diagnostics_.count("fix");
  diagnostics_.markFix();
  diagnostics_.ok();
  publish();
}

void PoseEstimatorNodelet::publishDebugImage(const sensor_msgs::ImageConstPtr& image, const cv::Mat& mono8,
                                             const CodeReading& codes, const PoseResult& pose) {
  PipelineResult view;
  view.detection.found = codes.region.found;
  view.detection.roi = roiFromMsg(codes.region);
  view.codes = codesFromMsg(codes);
  view.pose = pose;
  view.fix = pose.fix;
  view.reason = pose.reason;
  debug_pub_.publish(cv_bridge::CvImage(image->header, sensor_msgs::image_encodings::BGR8, annotate(mono8, view)).toImageMsg());
}

}  // namespace ground_node_localization

PLUGINLIB_EXPORT_CLASS(ground_node_localization::PoseEstimatorNodelet, nodelet::Nodelet)
