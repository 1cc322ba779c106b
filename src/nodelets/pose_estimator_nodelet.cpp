// PoseEstimator: grid, orientation, the four candidates and the wearer's pose; the package's outputs.
//
// Thin over the core's PoseEstimator and wearerPoseInMap(). Pairs ground_node/image with
// ground_node/codes by exact stamp and publishes for every frame a NodeDetection; at a fix with a
// known node the four candidates (ground_node/pose_candidates) and, when the orientation is known,
// ground_node/pose and tf. It broadcasts tf, so it never subscribes lazily.
//
// tf_mode: map_to_base broadcasts map -> base at each fix (refused while odom -> base exists: two
// parents); map_to_odom broadcasts the correction map -> odom implied by the latest fix, re-sent at
// tf_rate stamped ahead by transform_tolerance (amcl style); none broadcasts nothing.
#include <cv_bridge/cv_bridge.h>
#include <dynamic_reconfigure/server.h>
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
#include <deque>
#include <memory>
#include <mutex>

#include "ground_node_localization/CodeReading.h"
#include "ground_node_localization/NodeDetection.h"
#include "ground_node_localization/PoseEstimatorConfig.h"
#include "ground_node_localization/pipeline.h"
#include "ground_node_localization/pose_estimator.h"
#include "ground_node_localization/wearer_pose.h"
#include "ros_conversions.h"
#include "nodelet_startup.h"
#include "stage_params.h"
#include "stage_diagnostics.h"

namespace ground_node_localization {

class PoseEstimatorNodelet : public nodelet::Nodelet {
 public:
  // Inputs and timers stop first, so that no callback runs while the members go away.
  ~PoseEstimatorNodelet() override {
    diagnostics_.stop();
    tf_timer_.stop();
    image_sub_.unsubscribe();
    codes_sub_.unsubscribe();
  }

 private:
  using Config = PoseEstimatorConfig;
  enum class TfMode { kMapToOdom, kMapToBase, kNone };

  void onInit() override;
  void onFrame(const sensor_msgs::ImageConstPtr& image, const CodeReadingConstPtr& codes);
  void onReconfigure(Config& config, uint32_t level);
  void onTfTimer(const ros::TimerEvent&);
  void resetState(const std::string& why);
  bool lookup(const std::string& target, const std::string& source, const ros::Time& stamp, Pose* pose,
              std::string* error);
  void publishDebugImage(const sensor_msgs::ImageConstPtr& image, const cv::Mat& mono8, const CodeReading& codes,
                         const PoseResult& pose);

  std::unique_ptr<NodeMap> node_map_;
  std::unique_ptr<PoseEstimator> estimator_;  // frame path only
  SurveyUncertainty survey_;                  // frame path only
  bool have_mount_normal_ = false;            // frame path only
  cv::Vec3d mount_normal_;                    // floor normal in the optical frame, from the mount

  std::mutex params_mutex_;
  PoseEstimatorParams pending_params_;
  SurveyUncertainty pending_survey_;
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
  tf2_ros::TransformBroadcaster tf_broadcaster_;

  // map -> odom, shared with the tf timer. A fix becomes a correction once odometry at its stamp
  // has arrived (it usually lags the image by up to one odometry period): the timer retries.
  struct PendingFix {
    ros::Time stamp;
    Pose base_in_map;
  };
  std::mutex correction_mutex_;
  bool have_correction_ = false;
  Pose map_to_odom_;
  ros::Time last_fix_stamp_;
  std::deque<PendingFix> pending_fixes_;
  ros::Timer tf_timer_;

  message_filters::Subscriber<sensor_msgs::Image> image_sub_;
  message_filters::Subscriber<CodeReading> codes_sub_;
  std::unique_ptr<message_filters::TimeSynchronizer<sensor_msgs::Image, CodeReading>> sync_;
  ros::Publisher pose_pub_, candidates_pub_, detections_pub_, debug_pub_;

  long frames_with_node_ = 0, fixes_ = 0;  // frame path only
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
  pending_survey_.position_sigma_m = config.survey_position_sigma_m;
  pending_survey_.yaw_sigma_rad = config.survey_yaw_sigma_deg * M_PI / 180.0;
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
  if (tf_mode_ == TfMode::kMapToOdom)
    tf_timer_ = nh.createTimer(ros::Duration(1.0 / tf_rate_hz_), &PoseEstimatorNodelet::onTfTimer, this);

  // Never lazy: this stage broadcasts tf, which nobody "subscribes" to.
  sync_.reset(new message_filters::TimeSynchronizer<sensor_msgs::Image, CodeReading>(10));
  sync_->connectInput(image_sub_, codes_sub_);
  sync_->registerCallback(
      boost::bind(&PoseEstimatorNodelet::onFrame, this, boost::placeholders::_1, boost::placeholders::_2));
  image_sub_.subscribe(nh, "ground_node/image", 5);
  codes_sub_.subscribe(nh, "ground_node/codes", 5);
  NODELET_INFO("PoseEstimator: %zu nodes, frames %s / %s / %s, tf_mode %s", node_map_->size(), map_frame_.c_str(),
               odom_frame_.c_str(), base_frame_.c_str(), mode.c_str());
}

void PoseEstimatorNodelet::onReconfigure(Config& config, uint32_t) {
  const PoseEstimatorParams params = toParams(config);
  if (!acceptReconfigure(params, getName())) return;
  std::lock_guard<std::mutex> lock(params_mutex_);
  pending_params_ = params;
  pending_survey_.position_sigma_m = config.survey_position_sigma_m;
  pending_survey_.yaw_sigma_rad = config.survey_yaw_sigma_deg * M_PI / 180.0;
  params_changed_ = true;
}

void PoseEstimatorNodelet::resetState(const std::string& why) {
  NODELET_WARN("%s: state reset (tf buffer cleared, no correction until the next fix)", why.c_str());
  tf_buffer_->clear();
  std::lock_guard<std::mutex> lock(correction_mutex_);
  have_correction_ = false;
  pending_fixes_.clear();
}

bool PoseEstimatorNodelet::lookup(const std::string& target, const std::string& source, const ros::Time& stamp,
                                  Pose* pose, std::string* error) {
  try {
    const geometry_msgs::TransformStamped t = tf_buffer_->lookupTransform(target, source, stamp);
    *pose = fromTransformMsg(t.transform);
    return true;
  } catch (const tf2::TransformException& e) {
    *error = e.what();
    return false;
  }
}

void PoseEstimatorNodelet::onTfTimer(const ros::TimerEvent&) {
  geometry_msgs::TransformStamped t;
  {
    std::lock_guard<std::mutex> lock(correction_mutex_);
    while (!pending_fixes_.empty()) {
      const PendingFix& fix = pending_fixes_.front();
      Pose base_in_odom;
      std::string error;
      if (lookup(odom_frame_, base_frame_, fix.stamp, &base_in_odom, &error)) {
        map_to_odom_ = fix.base_in_map * base_in_odom.inverse();
        have_correction_ = true;
        last_fix_stamp_ = fix.stamp;
      } else if ((ros::Time::now() - fix.stamp).toSec() < 1.0) {
        break;  // odometry for this stamp may still come
      } else {
        const std::string message = "No odometry " + odom_frame_ + " -> " + base_frame_ + " at the fix (" + error +
                                    "): is the visual odometry running? (tf_mode:=map_to_base without it)";
        NODELET_ERROR_THROTTLE(5.0, "%s", message.c_str());
        diagnostics_.refuse("missing_odometry", message);
      }
      pending_fixes_.pop_front();
    }
    if (!have_correction_) return;
    const geometry_msgs::Pose p = toPoseMsg(map_to_odom_);
    t.transform.translation.x = p.position.x;
    t.transform.translation.y = p.position.y;
    t.transform.translation.z = p.position.z;
    t.transform.rotation = p.orientation;
  }
  // amcl style: stamped ahead so that tf never sees a repeated stamp and lookups at "now" succeed.
  t.header.stamp = ros::Time::now() + ros::Duration(transform_tolerance_s_);
  t.header.frame_id = map_frame_;
  t.child_frame_id = odom_frame_;
  tf_broadcaster_.sendTransform(t);
}

void PoseEstimatorNodelet::onFrame(const sensor_msgs::ImageConstPtr& image, const CodeReadingConstPtr& codes) {
  Stopwatch total;
  if (time_jump_.jumpedBack(image->header.stamp.toSec())) resetState("Image time jumped backwards");
  // The flip prior expects the floor normal as the real mount sees it: from tf once it is there.
  if (!have_mount_normal_) {
    Pose camera_in_base;
    std::string ignored;
    if (lookup(base_frame_, image->header.frame_id, ros::Time(0), &camera_in_base, &ignored)) {
      mount_normal_ = camera_in_base.rotation.t() * cv::Vec3d(0, 0, 1);  // base +z, standing, in the optical frame
      have_mount_normal_ = true;
      estimator_.reset();
    }
  }
  {
    std::lock_guard<std::mutex> lock(params_mutex_);
    if (params_changed_ || !estimator_) {
      PoseEstimatorParams params = pending_params_;
      if (have_mount_normal_) params.floor_normal_in_camera = mount_normal_;
      estimator_.reset(new PoseEstimator(node_map_->model(), node_map_.get(), params));
      survey_ = pending_survey_;
      params_changed_ = false;
    }
  }
  NodeDetectionPtr detection(new NodeDetection);
  detection->header = image->header;
  detection->node_id = -1;
  detection->focus_measure = codes->region.focus_measure;
  detection->sharp = codes->region.sharp;
  detection->stage_names = codes->region.stage_names;
  detection->stage_ms = codes->region.stage_ms;
  detection->stage_names.insert(detection->stage_names.end(), codes->stage_names.begin(), codes->stage_names.end());
  detection->stage_ms.insert(detection->stage_ms.end(), codes->stage_ms.begin(), codes->stage_ms.end());
  for (const Code& c : codes->codes) (c.accepted ? detection->payloads : detection->rejected_payloads).push_back(c.payload);

  auto finish = [&](const std::string& reason) {
    detection->has_node = reason.empty();
    detection->reason = reason;
    detection->stage_names.push_back("pose_total");
    detection->stage_ms.push_back(static_cast<float>(total.elapsedMs()));
    detections_pub_.publish(detection);
    diagnostics_.frame(total.elapsedMs());
    diagnostics_.set("fixes", std::to_string(fixes_));
    diagnostics_.set("frames with a node", std::to_string(frames_with_node_));
  };

  if (!codes->region.found) {
    if (debug_pub_.getNumSubscribers() > 0 && image->encoding == sensor_msgs::image_encodings::MONO8)
      publishDebugImage(image, cv_bridge::toCvShare(image)->image, *codes, PoseResult());
    return finish(codes->region.reason.empty() ? "no_node" : codes->region.reason);
  }
  std::string error;
  const CameraModel* camera = camera_cache_.update(codes->region.camera_info, &error);
  if (!camera) {
    diagnostics_.refuse("bad_camera_info", error);
    return finish("bad_calibration");
  }
  cv_bridge::CvImageConstPtr holder = cv_bridge::toCvShare(image);  // no copy
  const CodeReadResult code_result = codesFromMsg(*codes);
  const NodeGrid grid = gridFromMsg(*codes);  // CodeReader found it
  const PoseResult pose = estimator_->estimate(holder->image, roiFromMsg(codes->region), *camera, &code_result, &grid);
  appendTimes(pose.times, &detection->stage_names, &detection->stage_ms);
  detection->payloads.clear();
  detection->rejected_payloads.clear();
  for (const DecodedCode& c : pose.accepted_codes) detection->payloads.push_back(c.payload);
  for (const DecodedCode& c : pose.refused_codes) detection->rejected_payloads.push_back(c.payload);
  if (debug_pub_.getNumSubscribers() > 0) publishDebugImage(image, holder->image, *codes, pose);
  if (!pose.fix) return finish(pose.reason == FailureReason::kNone ? "no_fix" : reasonName(pose.reason));

  ++frames_with_node_;
  for (const cv::Point2f& p : pose.image_points) {
    geometry_msgs::Point point;
    point.x = p.x, point.y = p.y, point.z = 0.0;
    detection->image_points.push_back(point);
  }
  detection->reprojection_error_px = pose.reprojection_error_px;
  detection->candidate_margin = pose.candidate_margin;
  detection->oriented_by = static_cast<uint8_t>(pose.oriented_by);  // same numbering as NodeDetection
  detection->node_id = pose.node_id;
  detection->identified_by =
      pose.identified_by == IdentificationSource::kDecoded ? NodeDetection::IDENTIFIED_DECODED : NodeDetection::IDENTIFIED_NONE;
  const GroundNode* node = pose.node_id >= 0 ? node_map_->find(pose.node_id) : nullptr;
  if (!node) return finish("");  // a fix against an unknown node: candidates in the node frame only

  Pose camera_in_base;
  if (!lookup(base_frame_, image->header.frame_id, ros::Time(0), &camera_in_base, &error)) {
    const std::string message = "No mount transform " + base_frame_ + " -> " + image->header.frame_id + " (" + error +
                                "): publish the calibrated camera mount on /tf_static";
    NODELET_ERROR_THROTTLE(5.0, "%s", message.c_str());
    diagnostics_.refuse("missing_mount_transform", message);
    return finish("no_mount_transform");
  }
  const WearerPose wearer =
      wearerPoseInMap(pose.camera_in_node, pose.covariance, *node, node_map_->floorHeight(), camera_in_base, survey_);

  geometry_msgs::PoseArray candidates;
  candidates.header.stamp = image->header.stamp;
  candidates.header.frame_id = map_frame_;
  for (const Pose& p : wearer.base_in_map) candidates.poses.push_back(toPoseMsg(p));
  candidates_pub_.publish(candidates);

  // Four poses fit a node whose orientation is unknown: no pose until odometry picks one.
  if (pose.oriented_by == OrientationSource::kAmbiguous) return finish("");

  geometry_msgs::PoseWithCovarianceStamped out;
  out.header = candidates.header;
  out.pose.pose = candidates.poses[0];
  for (int r = 0; r < 6; ++r)
    for (int c = 0; c < 6; ++c) out.pose.covariance[6 * r + c] = wearer.covariance(r, c);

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
  } else if (tf_mode_ == TfMode::kMapToOdom) {
    std::lock_guard<std::mutex> lock(correction_mutex_);
    pending_fixes_.push_back({image->header.stamp, wearer.base_in_map[0]});
    if (pending_fixes_.size() > 30) pending_fixes_.pop_front();
  }
  pose_pub_.publish(out);
  ++fixes_;
  diagnostics_.count("fix");
  diagnostics_.markFix();
  diagnostics_.ok();
  finish("");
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
