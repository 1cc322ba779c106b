// rostest gtest node: the production localization.launch on a simulated bag, use_sim_time.
//
// The bag is played by rosbag play --wait-for-subscribers, so playback starts only once the
// pipeline and this node listen; this node reads the ground truth and the image stamps from the
// bag file itself, and waits until every image has its NodeDetection (the pipeline publishes one
// per frame) or a wall-clock limit runs out, which fails the test. Tolerances are test params.
#include <dynamic_reconfigure/client.h>
#include <geometry_msgs/PoseStamped.h>
#include <geometry_msgs/PoseWithCovarianceStamped.h>
#include <gtest/gtest.h>
#include <ros/ros.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <nav_msgs/Odometry.h>
#include <sensor_msgs/Image.h>
#include <tf2_ros/buffer.h>
#include <tf2_ros/transform_listener.h>

#include <cmath>
#include <map>
#include <mutex>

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
    for (const rosbag::MessageInstance& m : rosbag::View(bag, rosbag::TopicQuery(std::string("/camera/image_raw")))) {
      const auto image = m.instantiate<sensor_msgs::Image>();
      if (image) image_stamps_.push_back(image->header.stamp);
    }
    pose_sub_ = nh_.subscribe("ground_node/pose", 100, &BagRun::onPose, this);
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

  std::size_t fixCount() {
    std::lock_guard<std::mutex> lock(mutex_);
    return poses_.size();
  }

  void ignoreOdometry(const nav_msgs::OdometryConstPtr&) {}
  void ignoreTruth(const geometry_msgs::PoseStampedConstPtr&) {}
  void onPose(const geometry_msgs::PoseWithCovarianceStampedConstPtr& msg) {
    std::lock_guard<std::mutex> lock(mutex_);
    poses_.push_back(msg);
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
  std::vector<ground_node_localization::NodeDetectionConstPtr> detections_;
  ros::Subscriber pose_sub_, detection_sub_, odom_sub_, truth_sub_;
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
    if (!d->has_node) EXPECT_FALSE(d->reason.empty());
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
  if (!run.poses_.empty()) {
    for (const ros::Time& stamp : run.image_stamps_) {
      if (stamp < run.poses_.front()->header.stamp + ros::Duration(0.5)) continue;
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
  std::printf("[ measured ] tf map -> vest at %d of %d image stamps after the first fix, worst error %.4f m\n", tf_ok,
              tf_frames, tf_worst);
  std::printf("[ measured ] %zu images, %zu detections, %zu fixes; position error mean %.4f m, max %.4f m; "
              "yaw error max %.3f deg\n",
              run.image_stamps_.size(), run.detections_.size(), run.poses_.size(),
              run.poses_.empty() ? 0.0 : sum_position / run.poses_.size(), worst_position, worst_yaw);
}

// Raising NodeDetector's min_cluster_features above what any frame has stops the fixes from the
// next frame on; lowering it again brings them back.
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
  config.min_cluster_features = 1000;
  ASSERT_TRUE(client.setConfiguration(config));
  const ros::Time raised = ros::Time::now();
  ASSERT_TRUE(run.waitForSimTime(raised + ros::Duration(phase_s), 30.0));
  config.min_cluster_features = original;
  ASSERT_TRUE(client.setConfiguration(config));
  const ros::Time lowered = ros::Time::now();
  ASSERT_TRUE(run.waitForSimTime(lowered + ros::Duration(phase_s), 30.0));

  std::lock_guard<std::mutex> lock(run.mutex_);
  int blocked = 0, fixes_while_raised = 0, fixes_after = 0;
  for (const auto& d : run.detections_) {
    const ros::Time t = d->header.stamp;
    if (t > raised + ros::Duration(settle_s) && t < lowered) {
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

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "test_localization_bag");
  ros::AsyncSpinner spinner(2);
  spinner.start();
  const int result = RUN_ALL_TESTS();
  spinner.stop();
  return result;
}
