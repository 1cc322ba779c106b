// rostest gtest node: the production localization.launch on a simulated bag, use_sim_time.
//
// The bag is played by rosbag play --wait-for-subscribers, so playback starts only once the
// pipeline and this node listen; this node reads the ground truth and the image stamps from the
// bag file itself, and waits until every image has its NodeDetection (the pipeline publishes one
// per frame) or a wall-clock limit runs out, which fails the test. Tolerances are test params.
#include <diagnostic_msgs/DiagnosticArray.h>
#include <dynamic_reconfigure/client.h>
#include <geometry_msgs/PolygonStamped.h>
#include <geometry_msgs/PoseArray.h>
#include <geometry_msgs/PoseStamped.h>
#include <geometry_msgs/PoseWithCovarianceStamped.h>
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <nav_msgs/Odometry.h>
#include <sensor_msgs/CompressedImage.h>
#include <sensor_msgs/Image.h>
#include <tf2_ros/buffer.h>
#include <tf2_ros/transform_listener.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <iterator>
#include <map>
#include <numeric>
#include <mutex>
#include <set>
#include <sstream>

#include "ground_node_localization/NodeDetection.h"
#include "ground_node_localization/NodeDetectorConfig.h"

using ground_node_localization::NodeDetection;

namespace {

double yawOf(const geometry_msgs::Quaternion& q) {
  return std::atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z));
}

double angleDiff(double a, double b) { return std::remainder(a - b, 2.0 * M_PI); }

// Everything the test reads from the bag file and receives from the pipeline.
class BagRun {
 public:
  BagRun() : pnh_("~"), tf_buffer_(ros::Duration(120.0)), tf_listener_(tf_buffer_) {
    const std::string bag_path = pnh_.param<std::string>("bag", "");
    rosbag::Bag bag(bag_path, rosbag::bagmode::Read);
    for (const rosbag::MessageInstance& m : rosbag::View(bag, rosbag::TopicQuery(std::string("/ground_truth/pose")))) {
      const auto truth = m.instantiate<geometry_msgs::PoseStamped>();
      if (truth) truth_[truth->header.stamp.toNSec()] = truth->pose;
    }
    // Raw images, or a recording's CompressedImage (image_transport:=compressed).
    const std::vector<std::string> image_topics = {"/camera/image_raw", "/camera/image_raw/compressed"};
    for (const rosbag::MessageInstance& m : rosbag::View(bag, rosbag::TopicQuery(image_topics))) {
      if (const auto image = m.instantiate<sensor_msgs::Image>()) image_stamps_.push_back(image->header.stamp);
      if (const auto image = m.instantiate<sensor_msgs::CompressedImage>()) image_stamps_.push_back(image->header.stamp);
    }
    for (const rosbag::MessageInstance& m : rosbag::View(bag, rosbag::TopicQuery(std::string("/vo/odom")))) {
      const auto odom = m.instantiate<nav_msgs::Odometry>();
      if (odom) odometry_stamps_.push_back(odom->header.stamp);
    }
    pose_sub_ = nh_.subscribe("ground_node/pose", 100, &BagRun::onPose, this);
    candidates_sub_ = nh_.subscribe("ground_node/pose_candidates", 100, &BagRun::onCandidates, this);
    keep_out_sub_ = nh_.subscribe("ground_node/keep_out", 100, &BagRun::onKeepOut, this);
    diagnostics_sub_ = nh_.subscribe("/diagnostics", 100, &BagRun::onDiagnostics, this);
    detection_sub_ = nh_.subscribe("ground_node/detections", 100, &BagRun::onDetection, this);
    // rosbag play --wait-for-subscribers waits for a listener on every topic of the bag, these too.
    odom_sub_ = nh_.subscribe("/vo/odom", 10, &BagRun::ignoreOdometry, this);
    truth_sub_ = nh_.subscribe("/ground_truth/pose", 10, &BagRun::ignoreTruth, this);
  }

  // Spins until every image has a detection, or `wall_limit_s` passes.
  void waitForAllFrames(double wall_limit_s) {
    const ros::WallTime deadline = ros::WallTime::now() + ros::WallDuration(wall_limit_s);
    while (ros::ok() && ros::WallTime::now() < deadline) {
      {
        std::lock_guard<std::mutex> lock(mutex_);
        if (detections_.size() >= image_stamps_.size()) return;
      }
      ros::WallDuration(0.05).sleep();
    }
  }

  // Spins until the simulated clock reaches `t`, or the wall limit.
  bool waitForSimTime(const ros::Time& t, double wall_limit_s) {
    const ros::WallTime deadline = ros::WallTime::now() + ros::WallDuration(wall_limit_s);
    while (ros::ok() && ros::WallTime::now() < deadline) {
      if (ros::Time::now() >= t) return true;
      ros::WallDuration(0.01).sleep();
    }
    return false;
  }

  std::size_t zoneCount() {
    std::lock_guard<std::mutex> lock(mutex_);
    return std::count_if(keep_outs_.begin(), keep_outs_.end(), [](const auto& k) { return !k->polygon.points.empty(); });
  }

  std::size_t fixCount() {
    std::lock_guard<std::mutex> lock(mutex_);
    return poses_.size();
  }

  // When the start was confirmed: the newest pose stamped at or before the first zone on keep_out (the
  // poses before it are an unconfirmed start's, published untrusted: publish_unconfirmed_start, no tf).
  // No zone at all: the first pose. Call with mutex_ held.
  ros::Time confirmedAt() const {
    if (poses_.empty()) return ros::Time();
    const auto zone = std::find_if(keep_outs_.begin(), keep_outs_.end(),
                                   [](const auto& k) { return !k->polygon.points.empty(); });
    if (zone == keep_outs_.end()) return poses_.front()->header.stamp;
    ros::Time at = poses_.front()->header.stamp;
    for (const auto& p : poses_)
      if (p->header.stamp <= (*zone)->header.stamp) at = std::max(at, p->header.stamp);
    return at;
  }

  void ignoreOdometry(const nav_msgs::OdometryConstPtr&) {}
  void ignoreTruth(const geometry_msgs::PoseStampedConstPtr&) {}
  void onPose(const geometry_msgs::PoseWithCovarianceStampedConstPtr& msg) {
    std::lock_guard<std::mutex> lock(mutex_);
    poses_.push_back(msg);
    pose_received_[msg->header.stamp.toNSec()] = ros::Time::now();
  }
  void onCandidates(const geometry_msgs::PoseArrayConstPtr& msg) {
    std::lock_guard<std::mutex> lock(mutex_);
    candidates_[msg->header.stamp.toNSec()] = msg;
  }
  void onKeepOut(const geometry_msgs::PolygonStampedConstPtr& msg) {
    std::lock_guard<std::mutex> lock(mutex_);
    keep_outs_.push_back(msg);
  }
  void onDiagnostics(const diagnostic_msgs::DiagnosticArrayConstPtr& msg) {
    std::lock_guard<std::mutex> lock(mutex_);
    for (const auto& status : msg->status)
      if (status.name.find("pose estimation") != std::string::npos) {
        pose_status_ = status;
        ++pose_status_count_;
      }
  }
  void onDetection(const ground_node_localization::NodeDetectionConstPtr& msg) {
    std::lock_guard<std::mutex> lock(mutex_);
    detections_.push_back(msg);
  }

  ros::NodeHandle nh_, pnh_;
  std::mutex mutex_;
  std::map<uint64_t, geometry_msgs::Pose> truth_;  // by stamp, ns
  std::vector<ros::Time> image_stamps_;
  std::vector<geometry_msgs::PoseWithCovarianceStampedConstPtr> poses_;
  std::map<uint64_t, ros::Time> pose_received_;  // by the pose's stamp (ns): when it arrived here (sim time)
  std::vector<ground_node_localization::NodeDetectionConstPtr> detections_;
  std::vector<ros::Time> odometry_stamps_;
  std::map<uint64_t, geometry_msgs::PoseArrayConstPtr> candidates_;  // by stamp, ns
  std::vector<geometry_msgs::PolygonStampedConstPtr> keep_outs_;
  diagnostic_msgs::DiagnosticStatus pose_status_;
  long pose_status_count_ = 0;
  ros::Subscriber pose_sub_, detection_sub_, odom_sub_, truth_sub_, candidates_sub_, keep_out_sub_, diagnostics_sub_;
  tf2_ros::Buffer tf_buffer_;
  tf2_ros::TransformListener tf_listener_;
};

}  // namespace

TEST(LocalizationBag, PoseMatchesGroundTruth) {
  BagRun run;
  ros::NodeHandle pnh("~");
  ASSERT_GT(run.image_stamps_.size(), 10u) << "the bag holds too few images";
  ASSERT_FALSE(run.truth_.empty()) << "the bag holds no /ground_truth/pose";
  const double max_position_error_m = pnh.param("max_position_error_m", 0.05);
  const double max_yaw_error_deg = pnh.param("max_yaw_error_deg", 2.0);
  const double min_detection_fraction = pnh.param("min_detection_fraction", 0.95);
  const int min_fixes = pnh.param("min_fixes", 10);
  run.waitForAllFrames(pnh.param("wall_limit_s", 120.0));

  std::lock_guard<std::mutex> lock(run.mutex_);
  const double detection_fraction = static_cast<double>(run.detections_.size()) / run.image_stamps_.size();
  EXPECT_GE(detection_fraction, min_detection_fraction)
      << run.detections_.size() << " NodeDetection messages for " << run.image_stamps_.size() << " images";
  for (const auto& d : run.detections_) {
    // No node: a reason says why; a node but no pose (unknown, unoriented, held back): a reason too.
    if (!d->has_node) {
      EXPECT_FALSE(d->reason.empty());
    }
    EXPECT_EQ(d->stage_names.size(), d->stage_ms.size());
  }
  EXPECT_GE(static_cast<int>(run.poses_.size()), min_fixes);
  double worst_position = 0.0, worst_yaw = 0.0, sum_position = 0.0;
  for (const auto& p : run.poses_) {
    const auto truth = run.truth_.find(p->header.stamp.toNSec());
    ASSERT_NE(truth, run.truth_.end()) << "a pose at " << p->header.stamp << " that is no image stamp";
    const double position_error = std::hypot(p->pose.pose.position.x - truth->second.position.x,
                                             p->pose.pose.position.y - truth->second.position.y);
    const double yaw_error =
        std::fabs(angleDiff(yawOf(p->pose.pose.orientation), yawOf(truth->second.orientation))) * 180.0 / M_PI;
    EXPECT_LE(position_error, max_position_error_m) << "at " << p->header.stamp;
    EXPECT_LE(yaw_error, max_yaw_error_deg) << "at " << p->header.stamp;
    EXPECT_GT(p->pose.covariance[0], 0.0);
    EXPECT_GT(p->pose.covariance[7], 0.0);
    worst_position = std::max(worst_position, position_error);
    worst_yaw = std::max(worst_yaw, yaw_error);
    sum_position += position_error;
  }
  // tf map -> vest (the correction map -> odom from the fixes, then the odometry) at every image
  // stamp after the first fix: it exists, and it is as close to the truth as the fixes allow.
  const double max_tf_error_m = pnh.param("max_tf_error_m", 0.05);
  int tf_ok = 0, tf_frames = 0;
  double tf_worst = 0.0;
  // expect_trusted false: a start nothing can confirm (standing on one node, require_start_confirmation):
  // its poses go out (publish_unconfirmed_start), but never a zone nor tf map -> odom.
  if (!pnh.param("expect_trusted", true)) {
    for (const ros::Time& stamp : run.image_stamps_) {
      ++tf_frames;
      tf_ok += run.tf_buffer_.canTransform("map", "odom", stamp);
    }
    int zones = 0;
    for (const auto& k : run.keep_outs_) zones += !k->polygon.points.empty();
    EXPECT_EQ(tf_ok, 0) << "tf map -> odom from a start nothing confirmed";
    EXPECT_GT(run.keep_outs_.size(), 50u);
    EXPECT_EQ(zones, 0) << "a keep_out zone from a start nothing confirmed";
    EXPECT_NE(run.pose_status_.message.find("start_unconfirmed"), std::string::npos) << run.pose_status_.message;
    std::printf("[ measured ] unconfirmed start: %zu poses, tf map -> odom at %d of %d image stamps, %d zones of "
                "%zu keep_out messages; diagnostics '%s'\n",
                run.poses_.size(), tf_ok, tf_frames, zones, run.keep_outs_.size(), run.pose_status_.message.c_str());
  } else if (!run.poses_.empty()) {
    const ros::Time confirmed = run.confirmedAt();  // tf map -> odom from then on
    for (const ros::Time& stamp : run.image_stamps_) {
      if (stamp < confirmed + ros::Duration(0.5)) continue;
      ++tf_frames;
      geometry_msgs::TransformStamped t;
      try {
        t = run.tf_buffer_.lookupTransform("map", "vest", stamp);
      } catch (const tf2::TransformException&) {
        continue;
      }
      ++tf_ok;
      const auto truth = run.truth_.find(stamp.toNSec());
      if (truth == run.truth_.end()) continue;
      const double e = std::hypot(t.transform.translation.x - truth->second.position.x,
                                  t.transform.translation.y - truth->second.position.y);
      tf_worst = std::max(tf_worst, e);
      EXPECT_LE(e, max_tf_error_m) << "tf map -> vest at " << stamp;
    }
    EXPECT_GE(tf_ok, 0.95 * tf_frames) << "tf map -> vest missing at image stamps";
  }
  if (pnh.param("expect_trusted", true))
    std::printf("[ measured ] tf map -> vest at %d of %d image stamps after the confirmed start, worst error %.4f m\n",
                tf_ok, tf_frames, tf_worst);
  std::printf("[ measured ] %zu images, %zu detections, %zu fixes; position error mean %.4f m, max %.4f m; "
              "yaw error max %.3f deg\n",
              run.image_stamps_.size(), run.detections_.size(), run.poses_.size(),
              run.poses_.empty() ? 0.0 : sum_position / run.poses_.size(), worst_position, worst_yaw);
}

// Raising NodeDetector's min_cluster_features above what any frame has (and turning tracking off,
// which would verify the predicted node without a search) stops the fixes from the next frame on;
// restoring both brings them back.
TEST(LocalizationBag, ReconfigureStopsAndRestoresFixes) {
  BagRun run;
  ros::NodeHandle pnh("~");
  const double settle_s = pnh.param("settle_s", 0.5);  // frames in flight when the change lands
  const double phase_s = pnh.param("phase_s", 2.5);
  const ros::WallTime deadline = ros::WallTime::now() + ros::WallDuration(60.0);
  while (run.fixCount() < 3 && ros::WallTime::now() < deadline) ros::WallDuration(0.05).sleep();
  ASSERT_GE(run.fixCount(), 3u) << "no fixes before the change: the bag does not suit this test";

  dynamic_reconfigure::Client<ground_node_localization::NodeDetectorConfig> client("node_detector");
  ground_node_localization::NodeDetectorConfig config;
  ASSERT_TRUE(client.getCurrentConfiguration(config, ros::Duration(5.0)));
  const int original = config.min_cluster_features;
  const bool original_tracking = config.tracking_enabled;
  // Tracking off as well: a tracked frame runs no search, so the search threshold would not show.
  config.min_cluster_features = 1000;
  config.tracking_enabled = false;
  ASSERT_TRUE(client.setConfiguration(config));
  const ros::Time raised = ros::Time::now();
  ASSERT_TRUE(run.waitForSimTime(raised + ros::Duration(phase_s), 30.0));
  config.min_cluster_features = original;
  config.tracking_enabled = original_tracking;
  ASSERT_TRUE(client.setConfiguration(config));
  const ros::Time lowered = ros::Time::now();
  ASSERT_TRUE(run.waitForSimTime(lowered + ros::Duration(phase_s), 30.0));

  std::lock_guard<std::mutex> lock(run.mutex_);
  // The change lands at NodeDetector between two frames, and frames leave the pipeline in order:
  // from the first frame refused for too few features to the last one, no frame may give a fix.
  ros::Time first_refused, last_refused;
  for (const auto& d : run.detections_) {
    if (d->reason != "too_few_features") continue;
    if (first_refused.isZero()) first_refused = d->header.stamp;
    last_refused = d->header.stamp;
  }
  ASSERT_FALSE(first_refused.isZero()) << "no frame refused after min_cluster_features was raised";
  EXPECT_LT(first_refused, raised + ros::Duration(settle_s)) << "the change took effect late";
  int blocked = 0, fixes_while_raised = 0, fixes_after = 0;
  for (const auto& d : run.detections_) {
    const ros::Time t = d->header.stamp;
    if (t >= first_refused && t <= last_refused) {
      ++blocked;
      if (d->reason.empty()) ++fixes_while_raised;
      else EXPECT_EQ(d->reason, "too_few_features");
    }
    if (t > lowered + ros::Duration(settle_s) && d->reason.empty()) ++fixes_after;
  }
  std::printf("[ measured ] frames while raised: %d (fixes %d); fixes after lowering: %d\n", blocked,
              fixes_while_raised, fixes_after);
  EXPECT_GT(blocked, 5);
  EXPECT_EQ(fixes_while_raised, 0);
  EXPECT_GT(fixes_after, 3);
}


namespace {

// <bag>_truth.csv: stamp_ns,node_id,rotation,code_px,blur_px per frame and node wholly in view.
std::map<uint64_t, std::set<long long>> readTruthCsv(const std::string& path) {
  std::map<uint64_t, std::set<long long>> out;
  std::ifstream in(path);
  std::string line;
  std::getline(in, line);  // header
  while (std::getline(in, line)) {
    std::istringstream row(line);
    std::string stamp, node;
    if (std::getline(row, stamp, ',') && std::getline(row, node, ','))
      out[std::stoull(stamp)].insert(std::stoll(node));
  }
  return out;
}

// <bag>_cells.csv: stamp_ns,node_id,cells_in_view,cells_visible,visible_mask per frame and node with a
// cell in the image; per frame, per node, the visible cells (in view, not occluded).
std::map<uint64_t, std::map<long long, int>> readCellsCsv(const std::string& path) {
  std::map<uint64_t, std::map<long long, int>> out;
  std::ifstream in(path);
  std::string line;
  std::getline(in, line);  // header
  while (std::getline(in, line)) {
    std::istringstream row(line);
    std::string stamp, node, in_view, visible;
    if (std::getline(row, stamp, ',') && std::getline(row, node, ',') && std::getline(row, in_view, ',') &&
        std::getline(row, visible, ','))
      out[std::stoull(stamp)][std::stoll(node)] = std::stoi(visible);
  }
  return out;
}

// <bag>_planted.csv: true_id,shown_id (stickers that carry another node's valid id).
std::set<long long> readPlantedShownIds(const std::string& path) {
  std::set<long long> out;
  std::ifstream in(path);
  std::string line;
  std::getline(in, line);
  while (std::getline(in, line)) {
    const auto comma = line.find(',');
    if (comma != std::string::npos) out.insert(std::stoll(line.substr(comma + 1)));
  }
  return out;
}

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<std::size_t>(q * (v.size() - 1) + 0.5))];
}

}  // namespace

// The odometry fusion on a walk whose codes mostly cannot be read, with the odometry drift of
// ground-node.md: the nodes named by projection are the right ones, the candidate chosen first is
// the right one, no published pose is wrong, a planted sticker moves nothing, and tf map -> vest
// exists at every image stamp with an error that grows no faster than the odometry's drift.
TEST(LocalizationBag, FusionOnDriftingWalk) {
  using ground_node_localization::NodeDetection;
  BagRun run;
  ros::NodeHandle pnh("~");
  auto truth_nodes = readTruthCsv(pnh.param<std::string>("truth_csv", ""));
  ASSERT_FALSE(truth_nodes.empty()) << "no frames with a whole node in the truth csv";
  // Partial-node truth (simulate's _cells.csv): a whole node an occluder covers partly is not whole.
  // A bag recorded elsewhere may have none; a partial-node goal needs it.
  const std::string cells_csv = pnh.param<std::string>("cells_csv", "");
  const double min_partial_fix_fraction = pnh.param("min_partial_fix_fraction", -1.0);  // < 0: not judged
  const auto visible_cells = readCellsCsv(cells_csv);
  if (min_partial_fix_fraction >= 0) {
    ASSERT_FALSE(visible_cells.empty()) << "no rows in '" << cells_csv << "'";
  }
  for (auto frame = truth_nodes.begin(); frame != truth_nodes.end();) {
    const auto cells = visible_cells.find(frame->first);
    if (cells != visible_cells.end())
      for (auto node = frame->second.begin(); node != frame->second.end();) {
        const auto n = cells->second.find(*node);
        node = n != cells->second.end() && n->second < 9 ? frame->second.erase(node) : std::next(node);
      }
    frame = frame->second.empty() ? truth_nodes.erase(frame) : std::next(frame);
  }
  const std::set<long long> planted = readPlantedShownIds(pnh.param<std::string>("planted_csv", ""));
  run.waitForAllFrames(pnh.param("wall_limit_s", 180.0));

  std::lock_guard<std::mutex> lock(run.mutex_);
  EXPECT_GE(run.detections_.size(), 0.95 * run.image_stamps_.size());
  // --- poses
  const double wrong_position_m = pnh.param("wrong_position_m", 0.15), wrong_yaw_deg = pnh.param("wrong_yaw_deg", 10.0);
  int wrong = 0;
  std::vector<double> errors, nees;
  std::map<uint64_t, double> pose_stamps;
  geometry_msgs::PoseWithCovarianceStampedConstPtr worst_fix;
  for (const auto& p : run.poses_) {
    const auto truth = run.truth_.find(p->header.stamp.toNSec());
    ASSERT_NE(truth, run.truth_.end());
    const double dx = p->pose.pose.position.x - truth->second.position.x;
    const double dy = p->pose.pose.position.y - truth->second.position.y;
    const double e = std::hypot(dx, dy);
    const double yaw_e =
        std::fabs(angleDiff(yawOf(p->pose.pose.orientation), yawOf(truth->second.orientation))) * 180.0 / M_PI;
    if (e > wrong_position_m || yaw_e > wrong_yaw_deg) {
      ++wrong;
      ADD_FAILURE() << "wrong fix at " << p->header.stamp << ": " << e << " m, " << yaw_e << " deg";
    }
    errors.push_back(e);
    if (e >= *std::max_element(errors.begin(), errors.end())) worst_fix = p;
    const auto& c = p->pose.covariance;
    const double det = c[0] * c[7] - c[1] * c[6];
    if (det > 0) nees.push_back((c[7] * dx * dx - 2 * c[1] * dx * dy + c[0] * dy * dy) / det / 2.0);
    pose_stamps[p->header.stamp.toNSec()] = e;
  }
  const double nees_mean = nees.empty() ? 0 : std::accumulate(nees.begin(), nees.end(), 0.0) / nees.size();
  // --- identification and candidates
  int projected = 0, projected_right = 0, decoded = 0, decoded_right = 0, planted_accepted = 0;
  int chosen = 0, chosen_right = 0, unverifiable = 0;
  std::string planted_seen;  // stamp:id(reason, found_by) of each, for the failure message
  std::vector<double> projection_errors;
  for (const auto& d : run.detections_) {
    if (d->node_id < 0) continue;
    const auto in_view = truth_nodes.find(d->header.stamp.toNSec());
    if (d->identified_by == NodeDetection::IDENTIFIED_DECODED && planted.count(d->node_id)) {
      ++planted_accepted;
      if (planted_seen.size() < 300)
        planted_seen += " " + std::to_string(d->header.stamp.toSec()) + ":" + std::to_string(d->node_id) + "(" +
                        (d->reason.empty() ? std::string("fix") : d->reason) + ", found_by " +
                        std::to_string(d->found_by) + ")";
    }
    if (in_view == truth_nodes.end()) {
      ++unverifiable;  // no node wholly in view by the truth: nothing to compare with
      continue;
    }
    const bool right = in_view->second.count(d->node_id) > 0;
    if (d->identified_by == NodeDetection::IDENTIFIED_PROJECTED) {
      ++projected;
      projected_right += right;
      if (!right) ADD_FAILURE() << "projection named node " << d->node_id << " at " << d->header.stamp;
      projection_errors.push_back(d->projection_error_m);
    } else if (d->identified_by == NodeDetection::IDENTIFIED_DECODED) {
      ++decoded;
      decoded_right += right;
    }
    const auto candidates = run.candidates_.find(d->header.stamp.toNSec());
    const auto truth = run.truth_.find(d->header.stamp.toNSec());
    if (d->oriented_by == NodeDetection::ORIENTED_ODOMETRY && d->reason.empty() && candidates != run.candidates_.end() &&
        truth != run.truth_.end() && right) {
      ++chosen;
      const auto& first = candidates->second->poses.front();
      chosen_right += std::fabs(angleDiff(yawOf(first.orientation), yawOf(truth->second.orientation))) < M_PI / 4 &&
                      std::hypot(first.position.x - truth->second.position.x,
                                 first.position.y - truth->second.position.y) < 0.5;
    }
  }
  // --- fixes per frame with a whole node in view, once the start is confirmed (keep-out contract: a
  // second decoded node must agree with the first through the odometry before keep_out has a zone;
  // the poses before go out untrusted), and before it.
  ASSERT_FALSE(run.poses_.empty()) << "no pose";
  const ros::Time confirmed = run.confirmedAt();
  const double start_confirmation_s = (confirmed - run.image_stamps_.front()).toSec();
  int frames_with_node = 0, fixes_with_node = 0, frames_before_confirmation = 0, fixes_before_confirmation = 0;
  for (const auto& t : truth_nodes) {
    if (t.first < confirmed.toNSec()) {
      ++frames_before_confirmation;
      fixes_before_confirmation += pose_stamps.count(t.first) > 0;
      continue;
    }
    ++frames_with_node;
    fixes_with_node += pose_stamps.count(t.first) > 0;
  }
  // --- fixes per frame with a partial node (no whole one: min_partial_cells to 8 cells visible, cut by
  // the border or occluded), once the start is confirmed.
  const int min_partial_cells = pnh.param("min_partial_cells", 5);
  int partial_frames = 0, partial_fixes = 0;
  std::vector<double> partial_errors;
  for (const auto& frame : visible_cells) {
    if (frame.first < confirmed.toNSec() || truth_nodes.count(frame.first)) continue;
    int most = 0;
    for (const auto& node : frame.second) most = std::max(most, node.second);
    if (most < min_partial_cells || most > 8) continue;
    ++partial_frames;
    const auto fix = pose_stamps.find(frame.first);
    if (fix == pose_stamps.end()) continue;
    ++partial_fixes;
    partial_errors.push_back(fix->second);
  }
  // --- tf map -> vest at every image stamp after the first fix; its error against a drift bound.
  int tf_frames = 0, tf_ok = 0, tf_over_bound = 0;
  double tf_worst = 0.0, max_correction_step = 0.0;
  ros::Time max_correction_stamp;
  const double fix_tolerance_m = pnh.param("tf_fix_tolerance_m", 0.05);
  // tf map -> odom is stamped ahead by transform_tolerance at tf_rate (amcl style), so tf at image stamp t
  // shows the corrections known about transform_tolerance before t: a fix enters tf at its arrival plus
  // this delay, and until then the drift since the fix before it still counts.
  const double correction_delay_s = pnh.param("tf_correction_delay_s", 0.15);
  const double scale_error = 0.02, heading_rw = 0.3 * M_PI / 180.0;
  if (!run.poses_.empty()) {
    // The fixes by the image stamp from which tf shows them: (visible from, fix stamp).
    std::vector<std::pair<ros::Time, ros::Time>> fixes_in_tf;
    for (const auto& p : run.poses_) {
      const auto received = run.pose_received_.find(p->header.stamp.toNSec());
      const ros::Time arrived = received != run.pose_received_.end() ? received->second : p->header.stamp;
      fixes_in_tf.emplace_back(std::max(arrived, p->header.stamp) + ros::Duration(correction_delay_s),
                               p->header.stamp);
    }
    std::sort(fixes_in_tf.begin(), fixes_in_tf.end());
    std::size_t next_fix_in_tf = 0;
    // Path of the truth from each image stamp on, to measure the drift since a fix's own stamp.
    std::map<uint64_t, double> path_at;  // by image stamp (ns): truth path length from the first image, m
    {
      double path = 0.0;
      const geometry_msgs::Pose* before = nullptr;
      for (const ros::Time& stamp : run.image_stamps_) {
        const auto truth = run.truth_.find(stamp.toNSec());
        if (truth == run.truth_.end()) continue;
        if (before) path += std::hypot(truth->second.position.x - before->position.x,
                                       truth->second.position.y - before->position.y);
        before = &truth->second;
        path_at[stamp.toNSec()] = path;
      }
    }
    const auto pathAt = [&](const ros::Time& t) {
      const auto at = path_at.lower_bound(t.toNSec());
      return at == path_at.end() ? (path_at.empty() ? 0.0 : path_at.rbegin()->second) : at->second;
    };
    ros::Time last_fix = confirmed;
    bool have_previous_correction = false;
    geometry_msgs::Transform previous_correction;
    for (const ros::Time& stamp : run.image_stamps_) {
      const auto truth = run.truth_.find(stamp.toNSec());
      if (truth == run.truth_.end()) continue;
      // The newest fix tf shows by now; the drift counts from that fix's stamp.
      while (next_fix_in_tf < fixes_in_tf.size() && fixes_in_tf[next_fix_in_tf].first <= stamp) {
        last_fix = std::max(last_fix, fixes_in_tf[next_fix_in_tf].second);
        ++next_fix_in_tf;
      }
      const double path_since_fix = std::max(0.0, pathAt(stamp) - pathAt(last_fix));
      if (stamp < confirmed + ros::Duration(0.5)) continue;
      ++tf_frames;
      geometry_msgs::TransformStamped t, correction;
      try {
        t = run.tf_buffer_.lookupTransform("map", "vest", stamp);
        correction = run.tf_buffer_.lookupTransform("map", "odom", stamp);
      } catch (const tf2::TransformException&) {
        continue;
      }
      ++tf_ok;
      const double e = std::hypot(t.transform.translation.x - truth->second.position.x,
                                  t.transform.translation.y - truth->second.position.y);
      tf_worst = std::max(tf_worst, e);
      // 3 sigma of the drift since the last fix: scale error along the path, heading random walk
      // swinging the path; plus what a fix itself may be off.
      const double age = (stamp - last_fix).toSec();
      const double bound = fix_tolerance_m + 3.0 * (scale_error * path_since_fix +
                                                   heading_rw * std::sqrt(std::max(age, 0.0)) * path_since_fix);
      if (e > bound) {
        ++tf_over_bound;
        ADD_FAILURE() << "tf map -> vest " << e << " m off at " << stamp << " (bound " << bound << " m, "
                      << path_since_fix << " m since the fix at " << last_fix << " that tf shows by then)";
      }
      if (have_previous_correction) {
        const double step = std::hypot(correction.transform.translation.x - previous_correction.translation.x,
                                       correction.transform.translation.y - previous_correction.translation.y);
        if (step > max_correction_step) max_correction_stamp = stamp;
        max_correction_step = std::max(max_correction_step, step);
      }
      previous_correction = correction.transform;
      have_previous_correction = true;
    }
  }
  // tf at odometry rate: map -> vest exists at (nearly) every odometry stamp after the first fix.
  int odom_frames = 0, odom_ok = 0;
  if (!run.poses_.empty()) {
    for (const ros::Time& stamp : run.odometry_stamps_) {
      if (stamp < confirmed + ros::Duration(0.5) || stamp > run.image_stamps_.back() - ros::Duration(0.5))
        continue;
      ++odom_frames;
      odom_ok += run.tf_buffer_.canTransform("map", "vest", stamp);
    }
  }

  std::printf("[ measured ] start confirmed %.2f s after the first image (%d frames with a whole node before, "
              "fixes on %d of them: the unconfirmed start's poses); "
              "after it %d frames with a whole node, %zu poses, fixes on %d (%.1f %%), wrong %d; error median "
              "%.4f p95 %.4f max %.4f m; NEES/2 mean %.2f (n %zu)\n",
              start_confirmation_s, frames_before_confirmation, fixes_before_confirmation, frames_with_node, run.poses_.size(), fixes_with_node,
              100.0 * fixes_with_node / frames_with_node, wrong, percentile(errors, 0.5), percentile(errors, 0.95),
              percentile(errors, 1.0), nees_mean, nees.size());
  if (!visible_cells.empty())
    std::printf("[ measured ] after the start, %d frames with a partial node (%d to 8 cells visible, no whole node): "
                "fixes on %d (%.1f %%), error median %.4f max %.4f m\n",
                partial_frames, min_partial_cells, partial_fixes,
                partial_frames ? 100.0 * partial_fixes / partial_frames : 0.0, percentile(partial_errors, 0.5),
                percentile(partial_errors, 1.0));
  if (worst_fix)
    std::printf("[ measured ] worst fix at %.3f: sigma x %.4f y %.4f m\n", worst_fix->header.stamp.toSec(),
                std::sqrt(worst_fix->pose.covariance[0]), std::sqrt(worst_fix->pose.covariance[7]));
  std::printf("[ measured ] projected right %d / %d, decoded right %d / %d, unverifiable %d, planted accepted %d; "
              "candidate right %d / %d; projection error median %.4f max %.4f m\n",
              projected_right, projected, decoded_right, decoded, unverifiable, planted_accepted, chosen_right, chosen,
              percentile(projection_errors, 0.5), percentile(projection_errors, 1.0));
  std::printf("[ measured ] tf map -> vest at %d / %d image stamps (worst %.4f m, %d over the drift bound), at %d / "
              "%d odometry stamps; largest map -> odom step between frames %.4f m (at %.3f)\n",
              tf_ok, tf_frames, tf_worst, tf_over_bound, odom_ok, odom_frames, max_correction_step,
              max_correction_stamp.toSec());

  // --- several nodes in view: the poses solved from more than one node (NodeDetection.joint_node_ids)
  std::vector<double> joint_errors, one_node_errors;
  for (const auto& d : run.detections_) {
    const auto pose = pose_stamps.find(d->header.stamp.toNSec());
    if (pose == pose_stamps.end()) continue;
    (d->joint_node_ids.empty() ? one_node_errors : joint_errors).push_back(pose->second);
  }
  std::printf("[ measured ] poses from several nodes %zu / %zu, error median %.4f max %.4f m (one node: median %.4f "
              "max %.4f m)\n", joint_errors.size(), run.poses_.size(), percentile(joint_errors, 0.5),
              percentile(joint_errors, 1.0), percentile(one_node_errors, 0.5), percentile(one_node_errors, 1.0));
  const double min_joint_fix_fraction = pnh.param("min_joint_fix_fraction", -1.0);  // < 0: not judged
  if (min_joint_fix_fraction >= 0) {
    EXPECT_GE(joint_errors.size(), min_joint_fix_fraction * run.poses_.size());
  }

  EXPECT_EQ(wrong, 0);
  EXPECT_LE(percentile(errors, 1.0), pnh.param("max_position_error_m", 0.05));
  EXPECT_GE(fixes_with_node, pnh.param("min_fix_fraction", 0.75) * frames_with_node);
  if (min_partial_fix_fraction >= 0) {
    EXPECT_GE(partial_frames, pnh.param("min_partial_frames", 10)) << "too few partial-node frames to judge";
    EXPECT_GE(partial_fixes, min_partial_fix_fraction * partial_frames);
  }
  EXPECT_LE(start_confirmation_s, pnh.param("max_start_confirmation_s", 15.0));
  EXPECT_GE(projected, pnh.param("min_projected", 20)) << "too few nodes named by projection to judge";
  EXPECT_GE(projected_right, pnh.param("min_right_node_fraction", 0.995) * projected);
  EXPECT_GE(chosen_right, pnh.param("min_right_candidate_fraction", 0.99) * chosen);
  EXPECT_EQ(planted_accepted, 0) << "a planted sticker's id was taken as decoded:" << planted_seen;
  EXPECT_LE(percentile(projection_errors, 0.5), pnh.param("max_projection_error_median_m", 0.05));
  EXPECT_LE(percentile(projection_errors, 1.0), pnh.param("max_projection_error_m", 0.15));
  EXPECT_GE(nees_mean, pnh.param("min_nees", 0.3));
  EXPECT_LE(nees_mean, pnh.param("max_nees", 3.0));
  EXPECT_GE(tf_ok, 0.98 * tf_frames);
  EXPECT_GE(odom_ok, 0.98 * odom_frames);
  EXPECT_LE(max_correction_step, pnh.param("max_correction_step_m", 0.05));
}

// While fixes come, keep_out is a circle that holds the wearer; once they stop (NodeDetector
// reconfigured to find nothing), it empties after max_fix_age and diagnostics say ERROR.
TEST(LocalizationBag, KeepOutEmptiesWhenFixesStop) {
  BagRun run;
  ros::NodeHandle pnh("~");
  const double max_fix_age_s = pnh.param("max_fix_age_s", 3.0);
  const ros::WallTime deadline = ros::WallTime::now() + ros::WallDuration(60.0);
  // Fixes and a zone: the poses of an unconfirmed start come before any zone (publish_unconfirmed_start).
  while ((run.fixCount() < 5 || run.zoneCount() == 0) && ros::WallTime::now() < deadline)
    ros::WallDuration(0.05).sleep();
  ASSERT_GE(run.fixCount(), 5u) << "no fixes: the bag does not suit this test";
  ASSERT_GT(run.zoneCount(), 0u) << "no keep_out zone: the start was never confirmed";
  ASSERT_TRUE(run.waitForSimTime(ros::Time::now() + ros::Duration(1.0), 30.0));
  int inside = 0, circles = 0;
  {
    std::lock_guard<std::mutex> lock(run.mutex_);
    for (const auto& k : run.keep_outs_) {
      if (k->polygon.points.size() < 3) continue;
      ++circles;
      EXPECT_EQ(k->header.frame_id, "map");
      // The truth nearest in time (truth comes at image stamps).
      auto truth = run.truth_.lower_bound(k->header.stamp.toNSec());
      if (truth == run.truth_.end()) continue;
      double cx = 0, cy = 0;
      for (const auto& p : k->polygon.points) cx += p.x, cy += p.y;
      cx /= k->polygon.points.size(), cy /= k->polygon.points.size();
      const double radius = std::hypot(k->polygon.points[0].x - cx, k->polygon.points[0].y - cy);
      inside += std::hypot(truth->second.position.x - cx, truth->second.position.y - cy) < radius;
    }
  }
  EXPECT_GT(circles, 10);
  EXPECT_GE(inside, 0.99 * circles);

  // No node found any more: too few features, and no bright-square fallback for blurred frames.
  dynamic_reconfigure::Client<ground_node_localization::NodeDetectorConfig> client("node_detector");
  ground_node_localization::NodeDetectorConfig config;
  ASSERT_TRUE(client.getCurrentConfiguration(config, ros::Duration(5.0)));
  config.min_cluster_features = 1000;
  config.bright_square_fallback = false;
  config.tracking_enabled = false;  // a tracked frame would verify the predicted node without a search
  ASSERT_TRUE(client.setConfiguration(config));
  // Once frames are refused, the last fix is known; keep_out must empty max_fix_age after it.
  ros::Time last_fix;
  const ros::WallTime refuse_deadline = ros::WallTime::now() + ros::WallDuration(30.0);
  bool refused = false;
  while (!refused && ros::WallTime::now() < refuse_deadline) {
    ros::WallDuration(0.05).sleep();
    std::lock_guard<std::mutex> lock(run.mutex_);
    for (const auto& d : run.detections_) refused = refused || d->reason == "too_few_features";
  }
  ASSERT_TRUE(refused) << "NodeDetector never refused a frame after the change";
  {
    std::lock_guard<std::mutex> lock(run.mutex_);
    last_fix = run.poses_.back()->header.stamp;
  }
  ASSERT_TRUE(run.waitForSimTime(last_fix + ros::Duration(max_fix_age_s + 1.0), 60.0));
  // Diagnostics come once a second (wall clock): wait for two more, so that one was made after
  // the zone emptied.
  long seen = 0;
  {
    std::lock_guard<std::mutex> lock(run.mutex_);
    seen = run.pose_status_count_;
  }
  const ros::WallTime diagnostics_deadline = ros::WallTime::now() + ros::WallDuration(10.0);
  while (ros::WallTime::now() < diagnostics_deadline) {
    {
      std::lock_guard<std::mutex> lock(run.mutex_);
      if (run.pose_status_count_ >= seen + 2) break;
    }
    ros::WallDuration(0.05).sleep();
  }
  std::lock_guard<std::mutex> lock(run.mutex_);
  EXPECT_GE(run.pose_status_count_, seen + 2) << "no diagnostics after the zone emptied";
  EXPECT_EQ(run.poses_.back()->header.stamp, last_fix) << "fixes went on after NodeDetector refused frames";
  ASSERT_FALSE(run.keep_outs_.empty());
  const auto& latest = run.keep_outs_.back();
  EXPECT_GT(latest->header.stamp, last_fix + ros::Duration(max_fix_age_s));
  EXPECT_TRUE(latest->polygon.points.empty()) << "keep_out still a zone " << (latest->header.stamp - last_fix).toSec()
                                              << " s after the last fix";
  EXPECT_EQ(run.pose_status_.level, diagnostic_msgs::DiagnosticStatus::ERROR) << run.pose_status_.message;
  EXPECT_NE(run.pose_status_.message.find("keep_out"), std::string::npos) << run.pose_status_.message;
  std::printf("[ measured ] keep_out: %d circles, truth inside %d; after the fixes stopped: '%s'\n", circles, inside,
              run.pose_status_.message.c_str());
}

// With decoding made impossible (min_codes_to_identify 8 and a fast walk), nothing is absolute
// until rviz's "2D Pose Estimate" arrives on initialpose; from then on nodes are named by
// projection and every pose is right.
TEST(LocalizationBag, InitialPoseStartsLocalization) {
  BagRun run;
  ros::NodeHandle nh;
  ros::Publisher initial_pose = nh.advertise<geometry_msgs::PoseWithCovarianceStamped>("initialpose", 1, true);
  ros::NodeHandle pnh("~");
  const double at_s = pnh.param("initial_pose_after_s", 2.0);
  // The clock starts with the bag.
  const ros::WallTime deadline = ros::WallTime::now() + ros::WallDuration(60.0);
  while (ros::Time::now().isZero() && ros::WallTime::now() < deadline) ros::WallDuration(0.01).sleep();
  ASSERT_FALSE(ros::Time::now().isZero()) << "the bag never started";
  const ros::Time start = run.image_stamps_.front();
  ASSERT_TRUE(run.waitForSimTime(start + ros::Duration(at_s), 60.0));
  std::size_t poses_before = 0;
  ros::Time sent;
  {
    std::lock_guard<std::mutex> lock(run.mutex_);
    poses_before = run.poses_.size();
    // The truth now (the latest truth stamp not after the clock), a little off, as a click would be.
    const ros::Time now = ros::Time::now();
    auto truth = run.truth_.upper_bound(now.toNSec());
    ASSERT_NE(truth, run.truth_.begin());
    --truth;
    geometry_msgs::PoseWithCovarianceStamped msg;
    msg.header.frame_id = "map";
    msg.header.stamp.fromNSec(truth->first);
    msg.pose.pose = truth->second;
    msg.pose.pose.position.x += 0.03;
    msg.pose.pose.position.y -= 0.02;
    msg.pose.covariance[0] = msg.pose.covariance[7] = 0.05 * 0.05;
    msg.pose.covariance[35] = std::pow(3.0 * M_PI / 180.0, 2);
    initial_pose.publish(msg);
    sent = now;
  }
  run.waitForAllFrames(pnh.param("wall_limit_s", 120.0));
  std::lock_guard<std::mutex> lock(run.mutex_);
  EXPECT_EQ(poses_before, 0u) << "absolute poses before the initial pose although nothing can be decoded";
  int after = 0, projected = 0;
  for (const auto& p : run.poses_) {
    const auto truth = run.truth_.find(p->header.stamp.toNSec());
    ASSERT_NE(truth, run.truth_.end());
    EXPECT_LT(std::hypot(p->pose.pose.position.x - truth->second.position.x,
                         p->pose.pose.position.y - truth->second.position.y),
              0.05)
        << "at " << p->header.stamp;
    after += p->header.stamp > sent;
  }
  for (const auto& d : run.detections_)
    projected += d->identified_by == ground_node_localization::NodeDetection::IDENTIFIED_PROJECTED;
  std::printf("[ measured ] initialpose at %.2f s: poses before %zu, after %d, named by projection %d\n", at_s,
              poses_before, after, projected);
  EXPECT_GT(after, pnh.param("min_poses_after", 50));
  EXPECT_GT(projected, 50);
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "test_localization_bag");
  ros::AsyncSpinner spinner(2);
  spinner.start();
  const int result = RUN_ALL_TESTS();
  spinner.stop();
  return result;
}
