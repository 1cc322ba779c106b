// KeepOutAggregator (planner side): every expected worker's ground_node/keep_out in one
// KeepOutArray on keep_out_array, at publish_rate, one entry per worker of ~workers in that order:
// VALID with the zone, EMPTY with the worker's own reason (from its /diagnostics), or UNKNOWN with
// why (never heard, silent for more than silent_periods tf periods, stale, wrong frame, malformed).
// A worker never vanishes from the list (KeepOutFleet, the core class, decides). keep_out_markers
// shows the zones in rviz, coloured by state (launch/fleet.rviz).
//
// The array goes out on a timer, not when a zone arrives: a dead worker sends nothing, and the
// planner must hear that it is UNKNOWN within silent_periods tf periods all the same.
#include <diagnostic_msgs/DiagnosticArray.h>
#include <geometry_msgs/PolygonStamped.h>
#include <nodelet/nodelet.h>
#include <pluginlib/class_list_macros.hpp>
#include <ros/ros.h>
#include <visualization_msgs/MarkerArray.h>

#include <array>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "callback_guard.h"
#include "ground_node_localization/KeepOutArray.h"
#include "ground_node_localization/keep_out_fleet.h"
#include "stage_diagnostics.h"
#include "worker_list_param.h"

namespace ground_node_localization {

class KeepOutAggregatorNodelet : public nodelet::Nodelet {
 public:
  ~KeepOutAggregatorNodelet() override {
    timer_.stop();
    for (auto& s : zone_subs_) s.shutdown();
    diagnostics_sub_.shutdown();
    diagnostics_.stop();
  }

 private:
  void onInit() override {
    ros::NodeHandle& nh = getNodeHandle();
    ros::NodeHandle& pnh = getPrivateNodeHandle();
    const std::vector<std::string> workers = workerListParam(pnh, getName());
    KeepOutFleetParams params;
    pnh.param("tf_rate", params.tf_rate_hz, params.tf_rate_hz);
    pnh.param("silent_periods", params.silent_periods, params.silent_periods);
    pnh.param("transform_tolerance", params.transform_tolerance_s, params.transform_tolerance_s);
    pnh.param("map_frame", params.map_frame, params.map_frame);
    pnh.param("reason_max_age", params.reason_max_age_s, params.reason_max_age_s);
    double publish_rate_hz = params.tf_rate_hz;
    pnh.param("publish_rate", publish_rate_hz, publish_rate_hz);
    std::string keep_out_topic = "ground_node/keep_out";
    pnh.param("keep_out_topic", keep_out_topic, keep_out_topic);
    if (!(publish_rate_hz >= 1 && publish_rate_hz <= 1000)) {
      NODELET_FATAL("Parameter out of range: publish_rate = %g (must be in [1, 1000] Hz)", publish_rate_hz);
      throw std::runtime_error("invalid ~publish_rate");
    }
    try {
      fleet_.reset(new KeepOutFleet(workers, params));
    } catch (const std::invalid_argument& e) {
      NODELET_FATAL("%s (parameters ~workers, ~tf_rate, ~silent_periods, ~transform_tolerance, ~reason_max_age)",
                    e.what());
      throw;
    }
    marker_frame_ = params.map_frame.empty() ? "map" : params.map_frame;
    last_label_.resize(workers.size());  // labels of workers never seen: a column at the map's origin
    for (std::size_t i = 0; i < workers.size(); ++i) last_label_[i] = {0.0, -1.0 - 0.5 * i};
    last_logged_state_.assign(workers.size(), -1);
    array_pub_ = nh.advertise<KeepOutArray>("keep_out_array", 10);
    markers_pub_ = nh.advertise<visualization_msgs::MarkerArray>("keep_out_markers", 2);
    diagnostics_.start(nh, pnh, getName(), "keep-out aggregator");
    for (std::size_t i = 0; i < workers.size(); ++i) {
      zone_subs_.push_back(nh.subscribe<geometry_msgs::PolygonStamped>(
          workers[i] + "/" + keep_out_topic, 10,
          [this, i](const geometry_msgs::PolygonStampedConstPtr& zone) { onZone(i, zone); },
          ros::VoidConstPtr(), ros::TransportHints().tcpNoDelay()));
    }
    diagnostics_sub_ = nh.subscribe("/diagnostics", 100, &KeepOutAggregatorNodelet::onDiagnostics, this);
    timer_ = nh.createTimer(ros::Duration(1.0 / publish_rate_hz), &KeepOutAggregatorNodelet::onTimer, this);
    NODELET_INFO("KeepOutAggregator: %zu workers (<worker>/%s), UNKNOWN after %.3f s of silence, keep_out_array at "
                 "%g Hz",
                 workers.size(), keep_out_topic.c_str(), params.silenceTimeoutS(), publish_rate_hz);
  }

  void onZone(std::size_t index, const geometry_msgs::PolygonStampedConstPtr& message) {
    guarded(getName(), "keep_out", &diagnostics_, [&]() {
      KeepOutZone zone;
      zone.stamp_s = message->header.stamp.toSec();
      zone.frame_id = message->header.frame_id;
      zone.points.reserve(message->polygon.points.size());
      for (const auto& p : message->polygon.points) zone.points.push_back({p.x, p.y, p.z});
      const ros::Time now = ros::Time::now();
      if (now.isZero()) return;  // sim time before the first /clock: no arrival time to judge silence by
      std::lock_guard<std::mutex> lock(mutex_);
      fleet_->receiveZone(index, zone, now.toSec());
    });
  }

  // The worker's PoseEstimator says why its zone is empty in its status's "keep_out" value.
  void onDiagnostics(const diagnostic_msgs::DiagnosticArrayConstPtr& message) {
    guarded(getName(), "diagnostics", &diagnostics_, [&]() {
      std::lock_guard<std::mutex> lock(mutex_);
      const double now_s = ros::Time::now().toSec();
      for (const auto& status : message->status) {
        for (const auto& kv : status.values) {
          if (kv.key != "keep_out") continue;
          for (std::size_t i = 0; i < fleet_->workers().size(); ++i)
            if (status.name.find("/" + fleet_->workers()[i] + "/") != std::string::npos)
              fleet_->receiveReason(i, kv.value, now_s);
        }
      }
    });
  }

  void onTimer(const ros::TimerEvent&) {
    guarded(getName(), "timer", &diagnostics_, [&]() { publish(); });
  }

  void publish() {
    const ros::Time now = ros::Time::now();
    if (now.isZero()) return;  // sim time before the first /clock
    std::vector<WorkerKeepOut> status;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (now.toSec() + 1.0 < last_now_s_) {  // a bag restarted: what was heard is of another time
        NODELET_WARN("KeepOutAggregator: time went back %.1f s; forgetting every worker's zone",
                     last_now_s_ - now.toSec());
        fleet_->reset();
      }
      last_now_s_ = now.toSec();
      status = fleet_->status(now.toSec());
    }
    KeepOutArray array;
    array.header.stamp = now;
    array.header.frame_id = marker_frame_;
    visualization_msgs::MarkerArray markers;
    int valid = 0;
    for (std::size_t i = 0; i < status.size(); ++i) {
      const WorkerKeepOut& w = status[i];
      KeepOut entry;
      entry.worker = w.worker;
      entry.state = static_cast<uint8_t>(w.state);
      entry.reason = w.reason;
      entry.silent_s = w.silent_s;
      if (w.heard) {
        entry.last_received.fromSec(w.received_s);
        entry.zone.header.stamp.fromSec(w.zone.stamp_s);
        entry.zone.header.frame_id = w.zone.frame_id;
      }
      for (const auto& p : w.zone.points) {
        geometry_msgs::Point32 q;
        q.x = p[0], q.y = p[1], q.z = p[2];
        entry.zone.polygon.points.push_back(q);
      }
      array.workers.push_back(entry);
      valid += w.state == KeepOutState::kValid;
      addMarkers(i, w, now, &markers);
      logTransition(i, w);
      diagnostics_.set(w.worker, std::string(keepOutStateName(w.state)) + (w.reason.empty() ? "" : ": " + w.reason));
    }
    array_pub_.publish(array);
    if (markers_pub_.getNumSubscribers() > 0) markers_pub_.publish(markers);
    diagnostics_.set("valid zones", std::to_string(valid) + " of " + std::to_string(status.size()));
  }

  void logTransition(std::size_t i, const WorkerKeepOut& w) {
    const int state = static_cast<int>(w.state);
    if (state == last_logged_state_[i]) return;
    last_logged_state_[i] = state;
    if (w.state == KeepOutState::kValid) {
      NODELET_INFO("KeepOutAggregator: %s VALID", w.worker.c_str());
    } else {
      NODELET_WARN("KeepOutAggregator: %s %s: %s", w.worker.c_str(), keepOutStateName(w.state), w.reason.c_str());
    }
  }

  // Zone outline (id 2i) and a label (id 2i + 1): green VALID, orange EMPTY, red UNKNOWN; the label of a
  // worker without a zone stays where its last valid zone was, so that rviz shows where it was last seen.
  void addMarkers(std::size_t i, const WorkerKeepOut& w, const ros::Time& now, visualization_msgs::MarkerArray* out) {
    visualization_msgs::Marker outline;
    outline.header.frame_id = marker_frame_;
    outline.header.stamp = now;
    outline.ns = "keep_out";
    outline.id = static_cast<int>(2 * i);
    outline.pose.orientation.w = 1.0;
    visualization_msgs::Marker label = outline;
    label.id = static_cast<int>(2 * i + 1);
    label.type = visualization_msgs::Marker::TEXT_VIEW_FACING;
    label.scale.z = 0.3;
    label.color.a = 1.0;
    if (w.state == KeepOutState::kValid) {
      outline.type = visualization_msgs::Marker::LINE_STRIP;
      outline.scale.x = 0.05;
      outline.color.g = 1.0, outline.color.a = 1.0;
      double cx = 0, cy = 0;
      for (const auto& p : w.zone.points) {
        geometry_msgs::Point q;
        q.x = p[0], q.y = p[1], q.z = 0.02;
        outline.points.push_back(q);
        cx += p[0] / w.zone.points.size(), cy += p[1] / w.zone.points.size();
      }
      outline.points.push_back(outline.points.front());
      last_label_[i] = {cx, cy};
      label.color.g = 1.0;
      label.text = w.worker;
    } else {
      outline.action = visualization_msgs::Marker::DELETE;
      label.color.r = 1.0, label.color.g = w.state == KeepOutState::kEmpty ? 0.6 : 0.0;
      label.text = w.worker + " " + keepOutStateName(w.state);
    }
    label.pose.position.x = last_label_[i][0];
    label.pose.position.y = last_label_[i][1];
    label.pose.position.z = 1.8;
    out->markers.push_back(outline);
    out->markers.push_back(label);
  }

  std::mutex mutex_;
  std::unique_ptr<KeepOutFleet> fleet_;
  double last_now_s_ = 0;
  std::string marker_frame_;
  std::vector<std::array<double, 2>> last_label_;
  std::vector<int> last_logged_state_;
  std::vector<ros::Subscriber> zone_subs_;
  ros::Subscriber diagnostics_sub_;
  ros::Publisher array_pub_, markers_pub_;
  ros::Timer timer_;
  StageDiagnostics diagnostics_;
};

}  // namespace ground_node_localization

PLUGINLIB_EXPORT_CLASS(ground_node_localization::KeepOutAggregatorNodelet, nodelet::Nodelet)
