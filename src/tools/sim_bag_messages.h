// The simulator's poses and optics as the ROS messages of interface.md's bag layout (simulate's
// fleet bags). simulate.cpp holds the same conversions for the single-worker bag (to be shared
// once its argument parsing has settled).
#pragma once

#include <cmath>
#include <cstdint>
#include <string>

#include <geometry_msgs/Pose.h>
#include <geometry_msgs/TransformStamped.h>
#include <ros/time.h>
#include <sensor_msgs/CameraInfo.h>

#include "ground_node_localization/sim/geometry.h"

namespace ground_node_localization {
namespace sim_bag {

constexpr std::uint32_t kBagStartSec = 1700000000;  // fixed, so that a seed gives the same bytes (as simulate.cpp)

inline ros::Time stampAt(double t_s) {
  const double whole = std::floor(t_s);
  std::uint32_t nsec = static_cast<std::uint32_t>(std::llround((t_s - whole) * 1e9));
  std::uint32_t sec = kBagStartSec + static_cast<std::uint32_t>(whole);
  if (nsec >= 1000000000u) ++sec, nsec -= 1000000000u;
  return ros::Time(sec, nsec);
}

inline geometry_msgs::Pose poseMsg(const sim::Pose& p) {
  geometry_msgs::Pose m;
  m.position.x = p.t[0], m.position.y = p.t[1], m.position.z = p.t[2];
  const auto q = p.quaternion();
  m.orientation.x = q[0], m.orientation.y = q[1], m.orientation.z = q[2], m.orientation.w = q[3];
  return m;
}

inline geometry_msgs::TransformStamped transformMsg(const sim::Pose& p, const ros::Time& stamp,
                                                    const std::string& parent, const std::string& child) {
  geometry_msgs::TransformStamped m;
  m.header.stamp = stamp;
  m.header.frame_id = parent;
  m.child_frame_id = child;
  m.transform.translation.x = p.t[0], m.transform.translation.y = p.t[1], m.transform.translation.z = p.t[2];
  const auto q = p.quaternion();
  m.transform.rotation.x = q[0], m.transform.rotation.y = q[1];
  m.transform.rotation.z = q[2], m.transform.rotation.w = q[3];
  return m;
}

inline sensor_msgs::CameraInfo cameraInfoMsg(const sim::CameraIntrinsics& k) {
  sensor_msgs::CameraInfo info;
  info.width = k.width;
  info.height = k.height;
  info.distortion_model = "plumb_bob";
  info.D.assign(k.distortion.begin(), k.distortion.end());
  info.K = {k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1};
  info.R = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  info.P = {k.fx, 0, k.cx, 0, 0, k.fy, k.cy, 0, 0, 0, 1, 0};
  return info;
}

}  // namespace sim_bag
}  // namespace ground_node_localization
