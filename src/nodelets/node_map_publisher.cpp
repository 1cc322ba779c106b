// NodeMapPublisher: the node map as rviz markers, cheap at 100,000 nodes.
//
// One SPHERE_LIST holds every node and one LINE_LIST every heading, so rviz draws the whole map
// in two draw calls; id labels are TEXT_VIEW_FACING markers only within label_radius of the
// wearer (the latest ground_node/pose), re-sent when the wearer has moved; the node in view
// (ground_node/detections) and the four candidates (ground_node/pose_candidates) follow each
// frame, and vanish after a second without news. The topic is latched;
// a subscriber that joins after a label update also gets the full map from the connect callback.
#include <geometry_msgs/PoseArray.h>
#include <geometry_msgs/PoseWithCovarianceStamped.h>
#include <nodelet/nodelet.h>
#include <pluginlib/class_list_macros.hpp>
#include <ros/ros.h>
#include <visualization_msgs/MarkerArray.h>

#include <cmath>
#include <mutex>

#include "ground_node_localization/NodeDetection.h"
#include "ground_node_localization/node_map.h"
#include "callback_guard.h"
#include "nodelet_startup.h"

namespace ground_node_localization {

class NodeMapPublisherNodelet : public nodelet::Nodelet {
 private:
  void onInit() override;
  void onPose(const geometry_msgs::PoseWithCovarianceStampedConstPtr& pose);
  void relabelAt(const geometry_msgs::PoseWithCovarianceStampedConstPtr& pose);
  void onDetection(const NodeDetectionConstPtr& detection);
  void showNodeInView(const NodeDetectionConstPtr& detection);
  void onCandidates(const geometry_msgs::PoseArrayConstPtr& candidates);
  void showCandidates(const geometry_msgs::PoseArrayConstPtr& candidates);
  void publishPartial(const visualization_msgs::MarkerArray& array);
  void onConnect(const ros::SingleSubscriberPublisher& subscriber);
  void sendMapTo(const ros::SingleSubscriberPublisher& subscriber);

  visualization_msgs::Marker baseMarker(const std::string& ns, int id, int type) const;
  visualization_msgs::MarkerArray mapMarkers() const;
  // Labels around (x, y) plus DELETEs for labels no longer shown; updates the label state.
  visualization_msgs::MarkerArray relabel(double x, double y);

  NodeMap map_;
  std::string frame_;
  double label_radius_m_ = 6.0;
  int max_labels_ = 300;
  double node_diameter_m_ = 0.1;
  double heading_length_m_ = 0.3;

  std::mutex mutex_;  // guards the label state below, shared by pose and connect callbacks
  double label_x_ = 0.0, label_y_ = 0.0;
  visualization_msgs::MarkerArray map_markers_;  // built once: spheres and headings
  visualization_msgs::MarkerArray labels_;       // the labels currently shown (ADD only)
  bool latched_is_full_map_ = true;

  ros::Publisher markers_pub_;
  ros::Subscriber pose_sub_, detection_sub_, candidates_sub_;
};

void NodeMapPublisherNodelet::onInit() {
  ros::NodeHandle& nh = getNodeHandle();
  ros::NodeHandle& pnh = getPrivateNodeHandle();

  checkParamsFileParam(pnh, getName());
  map_ = loadNodeMapParam(pnh, getName());
  const std::string path = pnh.param<std::string>("node_map", "");
  pnh.param("map_frame", frame_, std::string());
  if (frame_.empty()) frame_ = map_.frameId();
  pnh.param("label_radius", label_radius_m_, label_radius_m_);
  pnh.param("max_labels", max_labels_, max_labels_);
  pnh.param("node_diameter", node_diameter_m_, map_.model().sticker_size);
  pnh.param("heading_length", heading_length_m_, heading_length_m_);
  if (!(label_radius_m_ >= 0) || max_labels_ < 0 || !(node_diameter_m_ > 0) || !(heading_length_m_ > 0)) {
    NODELET_FATAL("Invalid marker parameters: label_radius=%g (>= 0), max_labels=%d (>= 0), node_diameter=%g (> 0), "
                  "heading_length=%g (> 0)",
                  label_radius_m_, max_labels_, node_diameter_m_, heading_length_m_);
    throw std::runtime_error("invalid NodeMapPublisher parameters");
  }

  // Labels start around the centre of the map's bounding box unless told otherwise.
  double min_x = 1e300, max_x = -1e300, min_y = 1e300, max_y = -1e300;
  for (const GroundNode& n : map_.nodes()) {
    min_x = std::min(min_x, n.x), max_x = std::max(max_x, n.x);
    min_y = std::min(min_y, n.y), max_y = std::max(max_y, n.y);
  }
  pnh.param("label_center_x", label_x_, 0.5 * (min_x + max_x));
  pnh.param("label_center_y", label_y_, 0.5 * (min_y + max_y));

  markers_pub_ = nh.advertise<visualization_msgs::MarkerArray>(
      "ground_node/markers", 1, boost::bind(&NodeMapPublisherNodelet::onConnect, this, boost::placeholders::_1),
      ros::SubscriberStatusCallback(), ros::VoidConstPtr(), true);
  {
    std::lock_guard<std::mutex> lock(mutex_);
    map_markers_ = mapMarkers();
    visualization_msgs::MarkerArray all = map_markers_;
    const visualization_msgs::MarkerArray labels = relabel(label_x_, label_y_);
    all.markers.insert(all.markers.end(), labels.markers.begin(), labels.markers.end());
    markers_pub_.publish(all);
  }
  pose_sub_ = nh.subscribe("ground_node/pose", 1, &NodeMapPublisherNodelet::onPose, this);
  detection_sub_ = nh.subscribe("ground_node/detections", 5, &NodeMapPublisherNodelet::onDetection, this);
  candidates_sub_ = nh.subscribe("ground_node/pose_candidates", 5, &NodeMapPublisherNodelet::onCandidates, this);
  NODELET_INFO("Node map %s: %zu nodes in frame '%s', labels within %.1f m of the wearer", path.c_str(), map_.size(),
               frame_.c_str(), label_radius_m_);
}

visualization_msgs::Marker NodeMapPublisherNodelet::baseMarker(const std::string& ns, int id, int type) const {
  visualization_msgs::Marker m;
  m.header.frame_id = frame_;
  m.ns = ns;
  m.id = id;
  m.type = type;
  m.action = visualization_msgs::Marker::ADD;
  m.pose.orientation.w = 1.0;
  m.frame_locked = false;
  return m;
}

visualization_msgs::MarkerArray NodeMapPublisherNodelet::mapMarkers() const {
  visualization_msgs::MarkerArray array;
  visualization_msgs::Marker spheres = baseMarker("nodes", 0, visualization_msgs::Marker::SPHERE_LIST);
  spheres.scale.x = spheres.scale.y = spheres.scale.z = node_diameter_m_;
  spheres.color.r = spheres.color.g = spheres.color.b = 0.95f;
  spheres.color.a = 1.0f;
  visualization_msgs::Marker headings = baseMarker("headings", 0, visualization_msgs::Marker::LINE_LIST);
  headings.scale.x = 0.02;  // line width, metres
  headings.color.r = 1.0f;
  headings.color.g = 0.4f;
  headings.color.a = 1.0f;
  spheres.points.reserve(map_.size());
  headings.points.reserve(2 * map_.size());
  const double z = map_.floorHeight();
  for (const GroundNode& n : map_.nodes()) {
    geometry_msgs::Point p;
    p.x = n.x, p.y = n.y, p.z = z;
    spheres.points.push_back(p);
    headings.points.push_back(p);
    p.x += heading_length_m_ * std::cos(n.yaw);
    p.y += heading_length_m_ * std::sin(n.yaw);
    headings.points.push_back(p);
  }
  array.markers.push_back(spheres);
  array.markers.push_back(headings);
  return array;
}

visualization_msgs::MarkerArray NodeMapPublisherNodelet::relabel(double x, double y) {
  visualization_msgs::MarkerArray array;
  std::vector<const GroundNode*> near = map_.withinRadius(x, y, label_radius_m_);
  if (static_cast<int>(near.size()) > max_labels_) near.resize(max_labels_);
  int id = 0;
  for (const GroundNode* n : near) {
    visualization_msgs::Marker label = baseMarker("node_ids", id++, visualization_msgs::Marker::TEXT_VIEW_FACING);
    label.pose.position.x = n->x;
    label.pose.position.y = n->y;
    label.pose.position.z = map_.floorHeight() + 0.15;
    label.scale.z = 0.12;  // text height, metres
    label.color.r = label.color.g = label.color.b = label.color.a = 1.0f;
    label.text = std::to_string(n->id);
    array.markers.push_back(label);
  }
  const int shown_before = static_cast<int>(labels_.markers.size());
  labels_ = array;
  for (int stale = id; stale < shown_before; ++stale) {
    visualization_msgs::Marker gone = baseMarker("node_ids", stale, visualization_msgs::Marker::TEXT_VIEW_FACING);
    gone.action = visualization_msgs::Marker::DELETE;
    array.markers.push_back(gone);
  }
  label_x_ = x, label_y_ = y;
  return array;
}

void NodeMapPublisherNodelet::onPose(const geometry_msgs::PoseWithCovarianceStampedConstPtr& pose) {
  guarded(getName(), "pose", nullptr, [&]() { relabelAt(pose); });
}

void NodeMapPublisherNodelet::relabelAt(const geometry_msgs::PoseWithCovarianceStampedConstPtr& pose) {
  const double x = pose->pose.pose.position.x, y = pose->pose.pose.position.y;
  if (!std::isfinite(x) || !std::isfinite(y)) return;
  std::lock_guard<std::mutex> lock(mutex_);
  // Re-label only after a real move: a quarter of the radius keeps nearby ids on screen.
  if (std::hypot(x - label_x_, y - label_y_) < 0.25 * label_radius_m_) return;
  markers_pub_.publish(relabel(x, y));
  latched_is_full_map_ = false;
}

void NodeMapPublisherNodelet::publishPartial(const visualization_msgs::MarkerArray& array) {
  std::lock_guard<std::mutex> lock(mutex_);
  markers_pub_.publish(array);
  latched_is_full_map_ = false;
}

void NodeMapPublisherNodelet::onDetection(const NodeDetectionConstPtr& detection) {
  guarded(getName(), "detection", nullptr, [&]() { showNodeInView(detection); });
}

void NodeMapPublisherNodelet::showNodeInView(const NodeDetectionConstPtr& detection) {
  visualization_msgs::MarkerArray array;
  visualization_msgs::Marker m = baseMarker("node_in_view", 0, visualization_msgs::Marker::CUBE);
  const GroundNode* node = detection->has_node && detection->node_id >= 0 ? map_.find(detection->node_id) : nullptr;
  if (node) {
    m.header.stamp = detection->header.stamp;
    m.pose.position.x = node->x;
    m.pose.position.y = node->y;
    m.pose.position.z = map_.floorHeight() + 0.005;
    m.pose.orientation.z = std::sin(0.5 * node->yaw);
    m.pose.orientation.w = std::cos(0.5 * node->yaw);
    m.scale.x = m.scale.y = 1.5 * map_.model().sticker_size;
    m.scale.z = 0.01;
    const bool decoded = detection->identified_by == NodeDetection::IDENTIFIED_DECODED;
    m.color.r = decoded ? 0.1f : 1.0f;  // green: read; yellow: named otherwise
    m.color.g = 0.9f;
    m.color.b = 0.1f;
    m.color.a = 0.8f;
    m.lifetime = ros::Duration(1.0);
  } else {
    m.action = visualization_msgs::Marker::DELETE;
  }
  array.markers.push_back(m);
  publishPartial(array);
}

void NodeMapPublisherNodelet::onCandidates(const geometry_msgs::PoseArrayConstPtr& candidates) {
  guarded(getName(), "candidates", nullptr, [&]() { showCandidates(candidates); });
}

void NodeMapPublisherNodelet::showCandidates(const geometry_msgs::PoseArrayConstPtr& candidates) {
  visualization_msgs::MarkerArray array;
  for (int i = 0; i < 4; ++i) {
    visualization_msgs::Marker m = baseMarker("candidates", i, visualization_msgs::Marker::ARROW);
    m.header = candidates->header;
    if (i < static_cast<int>(candidates->poses.size())) {
      m.pose = candidates->poses[i];
      m.pose.position.z = map_.floorHeight() + 0.02;
      m.scale.x = 0.4, m.scale.y = 0.04, m.scale.z = 0.04;  // arrow length, width, height: metres
      m.color.r = i == 0 ? 0.1f : 1.0f;  // the chosen one green, the others orange
      m.color.g = i == 0 ? 0.9f : 0.5f;
      m.color.b = 0.1f;
      m.color.a = i == 0 ? 1.0f : 0.6f;
      m.lifetime = ros::Duration(1.0);
    } else {
      m.action = visualization_msgs::Marker::DELETE;
    }
    array.markers.push_back(m);
  }
  publishPartial(array);
}

void NodeMapPublisherNodelet::onConnect(const ros::SingleSubscriberPublisher& subscriber) {
  guarded(getName(), "connect", nullptr, [&]() { sendMapTo(subscriber); });
}

void NodeMapPublisherNodelet::sendMapTo(const ros::SingleSubscriberPublisher& subscriber) {
  std::lock_guard<std::mutex> lock(mutex_);
  if (latched_is_full_map_) return;  // the latched message already holds everything
  visualization_msgs::MarkerArray all = map_markers_;
  all.markers.insert(all.markers.end(), labels_.markers.begin(), labels_.markers.end());
  subscriber.publish(all);
}

}  // namespace ground_node_localization

PLUGINLIB_EXPORT_CLASS(ground_node_localization::NodeMapPublisherNodelet, nodelet::Nodelet)
