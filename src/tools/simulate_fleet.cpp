#include "simulate_fleet.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <memory>
#include <stdexcept>

#include <geometry_msgs/PoseStamped.h>
#include <nav_msgs/Odometry.h>
#include <rosbag/bag.h>
#include <sensor_msgs/Image.h>
#include <tf2_msgs/TFMessage.h>

#include "sim_bag_messages.h"

namespace ground_node_localization {

namespace {

using sim_bag::cameraInfoMsg;
using sim_bag::poseMsg;
using sim_bag::stampAt;
using sim_bag::transformMsg;

// One worker's device: its walk, odometry, calibration and mount, its names.
struct Device {
  explicit Device(const sim::FleetWorker& w) : worker(w) {}
  sim::FleetWorker worker;
  std::vector<sim::OdometrySample> odometry;
  sim::CameraIntrinsics calibrated;
  sim::Pose mount_published;
  std::string odom_frame, vest_frame, optical_frame, topic_prefix;  // "worker_01/odom", ..., "/worker_01/"
  std::unique_ptr<std::ofstream> truth_csv;
  std::size_t next_odometry = 0;
};

struct FrameEvent {
  double start_s;
  std::size_t device;
  int index;
};

nav_msgs::Odometry odometryMsg(const sim::OdometrySample& s, const Device& d, const sim::OdometryOptions& options) {
  nav_msgs::Odometry vo;
  vo.header.stamp = stampAt(s.t_s);
  vo.header.frame_id = d.odom_frame;
  vo.child_frame_id = d.vest_frame;
  vo.pose.pose = poseMsg(s.odom_to_vest);
  vo.twist.twist.linear.x = s.linear_velocity[0], vo.twist.twist.linear.y = s.linear_velocity[1];
  vo.twist.twist.linear.z = s.linear_velocity[2];
  vo.twist.twist.angular.x = s.angular_velocity[0], vo.twist.twist.angular.y = s.angular_velocity[1];
  vo.twist.twist.angular.z = s.angular_velocity[2];
  // Drift grows with time: a covariance that says so (metres^2, radians^2), as in a single-worker bag.
  const double position_var = std::pow(0.01 + options.scale_error * 0.5 * s.t_s, 2);
  const double yaw_var = std::pow(options.heading_random_walk, 2) * std::max(s.t_s, 1.0);
  vo.pose.covariance[0] = vo.pose.covariance[7] = position_var;
  vo.pose.covariance[14] = 1e-4;
  vo.pose.covariance[21] = vo.pose.covariance[28] = 1e-5;
  vo.pose.covariance[35] = yaw_var;
  for (int k = 0; k < 6; ++k) vo.twist.covariance[7 * k] = k < 3 ? 0.01 : 0.001;
  return vo;
}

}  // namespace

void writeFleetBag(const FleetBagRequest& request) {
  if (!request.warehouse || !request.render) throw std::invalid_argument("writeFleetBag: no warehouse or renderer");
  sim::WalkOptions walk_options;
  walk_options.duration_s = request.duration_s;
  const std::vector<sim::FleetWorker> fleet =
      sim::planFleet(*request.warehouse, request.scenario, walk_options, request.seed, request.rate_hz, request.fleet);
  const std::string base = request.out_path.substr(0, request.out_path.size() - 4);
  const double exposure_s = request.scenario.conditions.exposure_ms * 1e-3;

  std::vector<Device> devices;
  devices.reserve(fleet.size());
  std::vector<FrameEvent> frames;
  for (std::size_t i = 0; i < fleet.size(); ++i) {
    devices.emplace_back(fleet[i]);
    Device& d = devices.back();
    const std::uint64_t seed = d.worker.seed;
    d.odometry = sim::simulateOdometry(d.worker.walk, request.odometry, seed);
    d.calibrated = sim::perturbCalibration(request.optics, request.calibration, seed);
    d.mount_published = sim::perturbPose(walk_options.mount, request.mount_error_m, request.mount_error_rad, seed);
    d.odom_frame = d.worker.name + "/odom";
    d.vest_frame = d.worker.name + "/vest";
    d.optical_frame = d.worker.name + "/down_camera_optical";
    d.topic_prefix = "/" + d.worker.name + "/";
    const std::string csv_path = base + "_" + d.worker.name + "_truth.csv";
    d.truth_csv.reset(new std::ofstream(csv_path));
    if (!*d.truth_csv) throw std::runtime_error("cannot write " + csv_path);
    *d.truth_csv << "stamp_ns,node_id,rotation,code_px,blur_px\n";
    for (int k = 0;; ++k) {
      const double start = d.worker.frame_phase_s + k / request.rate_hz;
      if (start + exposure_s > request.duration_s) break;
      frames.push_back({start, i, k});
    }
  }
  std::stable_sort(frames.begin(), frames.end(),
                   [](const FrameEvent& a, const FrameEvent& b) { return a.start_s < b.start_s; });
  request.warehouse->surveyedMap().saveFile(base + "_nodes.yaml");

  rosbag::Bag bag;
  bag.open(request.out_path, rosbag::bagmode::Write);
  const ros::Time t0 = stampAt(0.0);
  {
    // /tf_static: every device's mount in one latched message, as one static broadcaster sends it
    // (rosbag play keeps only a topic's last latched message for late subscribers).
    tf2_msgs::TFMessage message;
    for (const Device& d : devices) message.transforms.push_back(transformMsg(d.mount_published, t0, d.vest_frame, d.optical_frame));
    auto header = boost::make_shared<ros::M_string>();
    (*header)["callerid"] = "/simulate";
    (*header)["latching"] = "1";
    (*header)["type"] = ros::message_traits::datatype(message);
    (*header)["md5sum"] = ros::message_traits::md5sum(message);
    (*header)["message_definition"] = ros::message_traits::definition(message);
    bag.write("/tf_static", t0, message, header);
  }
  const auto writeTruth = [&](const Device& d, double t) {
    geometry_msgs::PoseStamped truth;
    truth.header.stamp = stampAt(t);
    truth.header.frame_id = "map";
    truth.pose = poseMsg(d.worker.walk.vestInMap(t));
    bag.write(d.topic_prefix + "ground_truth/pose", truth.header.stamp, truth);
  };
  const auto writeOdometryUpTo = [&](double t_s) {
    // Odometry of every device up to t_s, in time order across the devices.
    for (;;) {
      Device* next = nullptr;
      for (Device& d : devices)
        if (d.next_odometry < d.odometry.size() && d.odometry[d.next_odometry].t_s <= t_s &&
            (!next || d.odometry[d.next_odometry].t_s < next->odometry[next->next_odometry].t_s))
          next = &d;
      if (!next) return;
      const sim::OdometrySample& s = next->odometry[next->next_odometry++];
      const ros::Time stamp = stampAt(s.t_s);
      tf2_msgs::TFMessage tf;
      tf.transforms.push_back(transformMsg(s.odom_to_vest, stamp, next->odom_frame, next->vest_frame));
      bag.write("/tf", stamp, tf);
      bag.write(next->topic_prefix + "vo/odom", stamp, odometryMsg(s, *next, request.odometry));
      writeTruth(*next, s.t_s);
    }
  };

  const auto began = std::chrono::steady_clock::now();
  auto last_progress = began;
  for (std::size_t f = 0; f < frames.size(); ++f) {
    const FrameEvent& event = frames[f];
    Device& d = devices[event.device];
    const double start = event.start_s, mid = start + 0.5 * exposure_s;
    writeOdometryUpTo(mid);
    const sim::Walk& walk = d.worker.walk;
    const sim::ExposurePath path = [&](double fraction) { return walk.cameraInMap(start + fraction * exposure_s); };
    const sim::RenderedFrame frame = request.render(path, sim::mixSeed(d.worker.seed, 0xf7a3, event.index));
    const ros::Time stamp = stampAt(mid);
    sensor_msgs::Image image;
    image.header.stamp = stamp;
    image.header.frame_id = d.optical_frame;
    image.height = frame.image.rows;
    image.width = frame.image.cols;
    image.encoding = "mono8";
    image.is_bigendian = 0;
    image.step = frame.image.cols;
    image.data.assign(frame.image.data, frame.image.data + frame.image.total());
    bag.write(d.topic_prefix + "camera/image_raw", stamp, image);
    sensor_msgs::CameraInfo info = cameraInfoMsg(d.calibrated);
    info.header = image.header;
    bag.write(d.topic_prefix + "camera/camera_info", stamp, info);
    writeTruth(d, mid);
    std::vector<sim::NodeInView> whole;
    for (const sim::NodeInView& n : frame.nodes)
      if (n.whole) whole.push_back(n);
    const long long stamp_ns = static_cast<long long>(stamp.sec) * 1000000000LL + stamp.nsec;
    for (const sim::NodeInView& n : whole) {
      char row[160];
      std::snprintf(row, sizeof(row), "%lld,%lld,%d,%.3f,%.3f\n", stamp_ns, n.id, n.rotation, n.code_px, n.blur_px);
      *d.truth_csv << row;
    }
    if (request.frame_done) request.frame_done(frame, whole);
    const auto now = std::chrono::steady_clock::now();
    if (!request.quiet && (std::chrono::duration<double>(now - last_progress).count() >= 1.0 || f + 1 == frames.size())) {
      last_progress = now;
      const double elapsed = std::chrono::duration<double>(now - began).count();
      std::fprintf(stderr, "\rsimulate: frame %zu/%zu (%zu workers), %.1f frames/s   ", f + 1, frames.size(),
                   devices.size(), elapsed > 0 ? (f + 1) / elapsed : 0.0);
      if (f + 1 == frames.size()) std::fprintf(stderr, "\n");
    }
  }
  writeOdometryUpTo(1e18);  // after the last image
  bag.close();
  for (Device& d : devices) {
    d.truth_csv->flush();
    if (!*d.truth_csv) throw std::runtime_error("cannot write " + base + "_" + d.worker.name + "_truth.csv");
    std::printf("%s: starts over node %lld, truth in %s_%s_truth.csv\n", d.worker.name.c_str(),
                d.worker.walk.startNodeId(), base.c_str(), d.worker.name.c_str());
  }
}

}  // namespace ground_node_localization
