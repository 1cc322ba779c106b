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
// (amcl style; map_to_odom mode) and publishes ground_node/keep_out. It never subscribes lazily:
// it broadcasts tf, which nobody "subscribes" to.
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
#include <cmath>
#include <deque>
#include <memory>
#include <mutex>

#include "ground_node_localization/CodeReading.h"
#include "ground_node_localization/NodeDetection.h"
#include "ground_node_localization/PoseEstimatorConfig.h"
#include "ground_node_localization/localizer.h"
#include "ground_node_localization/pipeline.h"
#include "ground_node_localization/pose_estimator.h"
#include "ground_node_localization/wearer_pose.h"
#include "nodelet_startup.h"
#include "ros_conversions.h"
#include "stage_diagnostics.h"
#include "stage_params.h"

namespace ground_node_localization {

class PoseEstimatorNodelet : public nodelet::Nodelet {
 public:
  // Inputs, tf callbacks and timers stop first, so that no callback runs while the members go away.
  ~PoseEstimatorNodelet() override {
    diagnostics_.stop();
    tf_timer_.stop();
    image_sub_.unsubscribe();
    codes_sub_.unsubscribe();
    initial_pose_sub_.shutdown();
    if (tf_buffer_) tf_buffer_->_removeTransformsChangedListener(tf_changed_);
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
  void serveJobs();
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
  bool have_mount_normal_ = false;            // frame path only
  cv::Vec3d mount_normal_;                    // floor normal in the optical frame, from the mount

  std::mutex params_mutex_;
  PoseEstimatorParams pending_params_;
  LocalizerParams pending_localizer_params_;
  double pending_odometry_timeout_s_ = 0.2;
  bool params_changed_ = true;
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

  // The fusion state and the frames waiting for odometry; jobs_mutex_ before state_mutex_.
  std::mutex jobs_mutex_;
  std::deque<Job> jobs_;
  double odometry_timeout_s_ = 0.2;  // under jobs_mutex_
  std::mutex state_mutex_;
  std::unique_ptr<Localizer> localizer_;
  ros::Timer tf_timer_;

  message_filters::Subscriber<sensor_msgs::Image> image_sub_;
  message_filters::Subscriber<CodeReading> codes_sub_;
  std::unique_ptr<message_filters::TimeSynchronizer<sensor_msgs::Image, CodeReading>> sync_;
  ros::Subscriber initial_pose_sub_;
  ros::Publisher pose_pub_, candidates_pub_, detections_pub_, debug_pub_, keep_out_pub_;

  long frames_with_node_ = 0, fixes_ = 0;  // under jobs_mutex_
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
  pending_localizer_params_ = localizer_params;
  odometry_timeout_s_ = pending_odometry_timeout_s_ = config.odometry_timeout;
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
  debug_pub_ = nh.advertise<sensor_msgs::Image>("ground_node/debug_image", 2);
  keep_out_pub_ = nh.advertise<geometry_msgs::PolygonStamped>("ground_node/keep_out", 5);
  tf_timer_ = nh.createTimer(ros::Duration(1.0 / tf_rate_hz_), &PoseEstimatorNodelet::onTfTimer, this);
  initial_pose_sub_ = nh.subscribe("initialpose", 2, &PoseEstimatorNodelet::onInitialPose, this);
  // Frames waiting for odometry are served as soon as tf has it (called without tf's lock held).
  tf_changed_ = tf_buffer_->_addTransformsChangedListener(boost::bind(&PoseEstimatorNodelet::serveJobs, this));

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

void PoseEstimatorNodelet::onReconfigure(Config& config, uint32_t) {
  const PoseEstimatorParams params = toParams(config);
  if (!acceptReconfigure(params, getName())) return;
  LocalizerParams localizer_params = localizerParams(config);
  std::lock_guard<std::mutex> lock(params_mutex_);
  localizer_params.start_node_id = pending_localizer_params_.start_node_id;
  localizer_params.start_yaw_known = pending_localizer_params_.start_yaw_known;
  localizer_params.start_yaw_rad = pending_localizer_params_.start_yaw_rad;
  const std::string error = localizer_params.validate();
  if (!error.empty()) {
    NODELET_ERROR("%s: reconfigure refused: %s", getName().c_str(), error.c_str());
    return;
  }
  pending_params_ = params;
  pending_localizer_params_ = localizer_params;
  pending_odometry_timeout_s_ = config.odometry_timeout;
  params_changed_ = true;
}

void PoseEstimatorNodelet::resetState(const std::string& why) {
  NODELET_WARN("%s: state reset (tf buffer cleared, fusion restarted: no pose until the next fix)", why.c_str());
  tf_buffer_->clear();
  std::lock_guard<std::mutex> jobs_lock(jobs_mutex_);
  for (Job& job : jobs_) {
    job.detection->reason = "time_jumped_back";
    job.detection->has_node = false;
    detections_pub_.publish(job.detection);
  }
  jobs_.clear();
  std::lock_guard<std::mutex> lock(state_mutex_);
  localizer_->reset();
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
  const std::string frame = msg->header.frame_id.empty() ? map_frame_ : msg->header.frame_id;
  if (frame != map_frame_) {
    NODELET_ERROR_THROTTLE(5.0, "initialpose in frame '%s' ignored: give it in '%s'", frame.c_str(), map_frame_.c_str());
    diagnostics_.refuse("initialpose_frame", "initialpose not in " + map_frame_);
    return;
  }
  const Pose base_in_map = fromPoseMsg(msg->pose.pose);
  cv::Matx66d full;
  for (int i = 0; i < 36; ++i) full(i / 6, i % 6) = msg->pose.covariance[i];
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

void PoseEstimatorNodelet::onTfTimer(const ros::TimerEvent&) {
  serveJobs();  // ends the waits that timed out
  Pose base_in_odom;
  std::string error;
  ros::Time odom_stamp;
  const bool have_odometry = lookup(odom_frame_, base_frame_, ros::Time(0), &base_in_odom, &error, &odom_stamp);
  if (have_odometry) {
    std::lock_guard<std::mutex> lock(state_mutex_);
    localizer_->observeOdometry(odom_stamp.toSec(), base_in_odom);
  }
  publishKeepOut(tf_mode_ == TfMode::kMapToOdom && have_odometry, base_in_odom, odom_stamp);
  if (tf_mode_ != TfMode::kMapToOdom) return;
  Pose map_to_odom;
  {
    std::lock_guard<std::mutex> lock(state_mutex_);
    if (!localizer_->mapToOdom(&map_to_odom)) return;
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
  geometry_msgs::PolygonStamped msg;
  msg.header.frame_id = map_frame_;
  // With odometry the zone is where the odometry last saw the wearer; without, the last fix grown
  // by the speed bound until now.
  msg.header.stamp = have_odometry ? odom_stamp : ros::Time::now();
  KeepOut zone;
  {
    std::lock_guard<std::mutex> lock(state_mutex_);
    zone = localizer_->keepOut(msg.header.stamp.toSec(), have_odometry, base_in_odom);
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
  // interface.md: an empty zone is an ERROR, so that nobody mistakes "no zone" for "no wearer".
  diagnostics_.setStandingError(zone.valid ? "" : "keep_out empty: " + zone.reason + " (position sigma " + sigma +
                                                      " m); the planner gets no zone for this wearer");
}

void PoseEstimatorNodelet::onFrame(const sensor_msgs::ImageConstPtr& image, const CodeReadingConstPtr& codes) {
  Stopwatch total;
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
      if (params_changed_) {
        std::lock_guard<std::mutex> jobs_lock(jobs_mutex_);
        odometry_timeout_s_ = pending_odometry_timeout_s_;
        std::lock_guard<std::mutex> state_lock(state_mutex_);
        localizer_->setParams(pending_localizer_params_);
      }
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
  detection.stage_names.insert(detection.stage_names.end(), codes->stage_names.begin(), codes->stage_names.end());
  detection.stage_ms.insert(detection.stage_ms.end(), codes->stage_ms.begin(), codes->stage_ms.end());
  for (const Code& c : codes->codes) (c.accepted ? detection.payloads : detection.rejected_payloads).push_back(c.payload);

  // Every frame goes through the queue, so that detections leave in stamp order.
  auto enqueue = [&](const std::string& reason) {
    detection.has_node = job.localize;
    detection.reason = reason;
    job.vision_ms = total.elapsedMs();
    job.since_vision = Stopwatch();
    {
      std::lock_guard<std::mutex> lock(jobs_mutex_);
      jobs_.push_back(std::move(job));
    }
    serveJobs();
  };

  if (!codes->region.found) {
    if (debug_pub_.getNumSubscribers() > 0 && image->encoding == sensor_msgs::image_encodings::MONO8)
      publishDebugImage(image, cv_bridge::toCvShare(image)->image, *codes, PoseResult());
    return enqueue(codes->region.reason.empty() ? "no_node" : codes->region.reason);
  }
  std::string error;
  const CameraModel* camera = camera_cache_.update(codes->region.camera_info, &error);
  if (!camera) {
    diagnostics_.refuse("bad_camera_info", error);
    return enqueue("bad_calibration");
  }
  cv_bridge::CvImageConstPtr holder = cv_bridge::toCvShare(image);  // no copy
  const CodeReadResult code_result = codesFromMsg(*codes);
  const NodeGrid grid = gridFromMsg(*codes);  // CodeReader found it
  job.pose = estimator_->estimate(holder->image, roiFromMsg(codes->region), *camera, &code_result, &grid);
  const PoseResult& pose = job.pose;
  appendTimes(pose.times, &detection.stage_names, &detection.stage_ms);
  detection.payloads.clear();
  detection.rejected_payloads.clear();
  for (const DecodedCode& c : pose.accepted_codes) detection.payloads.push_back(c.payload);
  for (const DecodedCode& c : pose.refused_codes) detection.rejected_payloads.push_back(c.payload);
  if (debug_pub_.getNumSubscribers() > 0) publishDebugImage(image, holder->image, *codes, pose);
  if (!pose.fix) return enqueue(pose.reason == FailureReason::kNone ? "no_fix" : reasonName(pose.reason));

  for (const cv::Point2f& p : pose.image_points) {
    geometry_msgs::Point point;
    point.x = p.x, point.y = p.y, point.z = 0.0;
    detection.image_points.push_back(point);
  }
  detection.reprojection_error_px = pose.reprojection_error_px;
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
  std::lock_guard<std::mutex> lock(jobs_mutex_);
  while (!jobs_.empty()) {
    Job& job = jobs_.front();
    const ros::Time stamp = job.detection->header.stamp;
    bool have_odometry = false;
    Pose base_in_odom;
    if (job.localize && tf_mode_ == TfMode::kMapToOdom) {
      std::string error;
      have_odometry = lookup(odom_frame_, base_frame_, stamp, &base_in_odom, &error);
      if (!have_odometry) {
        Pose latest;
        ros::Time latest_stamp;
        std::string ignored;
        const bool odometry_runs = lookup(odom_frame_, base_frame_, ros::Time(0), &latest, &ignored, &latest_stamp);
        if (odometry_runs && latest_stamp < stamp && (ros::Time::now() - stamp).toSec() < odometry_timeout_s_)
          return;  // the odometry at this stamp is still to come
        const std::string message = "No odometry " + odom_frame_ + " -> " + base_frame_ + " at the image stamp (" +
                                    error + "): is the visual odometry running? (tf_mode:=map_to_base without it)";
        NODELET_ERROR_THROTTLE(5.0, "%s", message.c_str());
        diagnostics_.refuse("missing_odometry", message);
      }
    }
    finishJob(job, have_odometry, base_in_odom);
    jobs_.pop_front();
  }
}

// Called with jobs_mutex_ held.
void PoseEstimatorNodelet::finishJob(Job& job, bool have_odometry, const Pose& base_in_odom) {
  NodeDetection& detection = *job.detection;
  auto publish = [&]() {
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

  if (tf_mode_ == TfMode::kMapToBase) {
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
