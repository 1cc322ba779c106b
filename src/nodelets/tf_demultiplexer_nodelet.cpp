// TfDemultiplexer: one subscriber of the fleet's shared /tf and /tf_static that republishes each
// worker's transforms on that worker's own topics, <worker>/tf and <worker>/tf_static (latched, the
// worker's whole static set, as tf2's static broadcaster does). A worker's pipeline listens there
// (fleet.launch remaps its /tf and /tf_static), so it receives only its own frames.
//
// Why a demultiplexer: a tf2 listener deserializes every message of /tf before it can ignore a
// frame, so with one pipeline per worker on a shared /tf every pipeline pays for the whole fleet
// (N workers x (30 Hz odometry + 30 Hz map -> odom)), N^2 in all; a tf filter in each worker still
// receives everything. Here the fleet's traffic is deserialized once, and each message goes on to
// one worker. The sources need no change: the vests' odometry, rviz and the planner keep the one
// shared /tf (per-worker tf topics at the source would hide the workers from everyone else).
// Routing is by child frame (TfRouter): worker_07/odom, worker_07/vest, ... are worker_07's.
#include <nodelet/nodelet.h>
#include <pluginlib/class_list_macros.hpp>
#include <ros/ros.h>
#include <tf2_msgs/TFMessage.h>

#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "callback_guard.h"
#include "ground_node_localization/tf_router.h"
#include "stage_diagnostics.h"
#include "worker_list_param.h"

namespace ground_node_localization {

class TfDemultiplexerNodelet : public nodelet::Nodelet {
 public:
  ~TfDemultiplexerNodelet() override {
    tf_sub_.shutdown();
    tf_static_sub_.shutdown();
    diagnostics_.stop();
  }

 private:
  void onInit() override {
    ros::NodeHandle& nh = getNodeHandle();
    ros::NodeHandle& pnh = getPrivateNodeHandle();
    const std::vector<std::string> workers = workerListParam(pnh, getName());
    try {
      router_.reset(new TfRouter(workers));
    } catch (const std::invalid_argument& e) {
      NODELET_FATAL("Parameter ~workers: %s", e.what());
      throw;
    }
    pnh.param("forward_unrouted", forward_unrouted_, false);
    for (const std::string& w : workers) {
      tf_pubs_.push_back(nh.advertise<tf2_msgs::TFMessage>(w + "/tf", 100));
      tf_static_pubs_.push_back(nh.advertise<tf2_msgs::TFMessage>(w + "/tf_static", 10, true));
    }
    static_by_worker_.resize(workers.size());
    diagnostics_.start(nh, pnh, getName(), "tf demultiplexer");
    diagnostics_.set("workers", std::to_string(workers.size()));
    // No Nagle delay: odometry waits on these transforms (a frame is held until odom -> base is there).
    tf_sub_ = nh.subscribe<tf2_msgs::TFMessage>("/tf", 1000, &TfDemultiplexerNodelet::onTf, this,
                                                ros::TransportHints().tcpNoDelay());
    tf_static_sub_ = nh.subscribe<tf2_msgs::TFMessage>("/tf_static", 100, &TfDemultiplexerNodelet::onTfStatic, this,
                                                       ros::TransportHints().tcpNoDelay());
    NODELET_INFO("TfDemultiplexer: %s and %s to %zu workers' <worker>/tf and <worker>/tf_static%s",
                 tf_sub_.getTopic().c_str(), tf_static_sub_.getTopic().c_str(), workers.size(),
                 forward_unrouted_ ? " (unrouted frames to every worker)" : "");
  }

  void onTf(const tf2_msgs::TFMessageConstPtr& message) {
    guarded(getName(), "tf", &diagnostics_, [&]() { route(*message, message, /*latched=*/false); });
  }

  void onTfStatic(const tf2_msgs::TFMessageConstPtr& message) {
    guarded(getName(), "tf_static", &diagnostics_, [&]() { route(*message, message, /*latched=*/true); });
  }

  // `shared`: the message itself, republished as it is when all its transforms are one worker's
  // (the usual case: a vest's odom -> vest), so that nothing is copied.
  void route(const tf2_msgs::TFMessage& message, const tf2_msgs::TFMessageConstPtr& shared, bool latched) {
    const std::size_t n = tf_pubs_.size();
    int only = -2;  // -2: none yet, -3: several destinations
    std::vector<int> destination(message.transforms.size());
    for (std::size_t i = 0; i < message.transforms.size(); ++i) {
      destination[i] = router_->route(message.transforms[i].child_frame_id);
      if (destination[i] < 0) {
        diagnostics_.total("unrouted transforms");
        if (!forward_unrouted_) {
          NODELET_WARN_THROTTLE(10.0,
                                "TfDemultiplexer: transform %s -> %s belongs to no expected worker (no prefix of "
                                "~workers): dropped. Add the worker to ~workers, or set ~forward_unrouted to give "
                                "shared frames to every worker",
                                message.transforms[i].header.frame_id.c_str(),
                                message.transforms[i].child_frame_id.c_str());
          continue;
        }
      }
      only = only == -2 ? destination[i] : (only == destination[i] ? only : -3);
    }
    diagnostics_.count(latched ? "tf_static messages" : "tf messages");
    if (only == -2) return;
    if (!latched && only >= 0) {
      tf_pubs_[only].publish(shared);
      return;
    }
    std::vector<tf2_msgs::TFMessage> parts(n);
    for (std::size_t i = 0; i < message.transforms.size(); ++i) {
      if (destination[i] >= 0) {
        parts[destination[i]].transforms.push_back(message.transforms[i]);
      } else if (forward_unrouted_) {
        for (auto& part : parts) part.transforms.push_back(message.transforms[i]);
      }
    }
    for (std::size_t w = 0; w < n; ++w) {
      if (parts[w].transforms.empty()) continue;
      if (!latched) {
        tf_pubs_[w].publish(parts[w]);
        continue;
      }
      // Latched: the worker's whole static set in one message (a late listener gets one message, the last).
      tf2_msgs::TFMessage all;
      {
        std::lock_guard<std::mutex> lock(static_mutex_);
        for (const auto& t : parts[w].transforms) static_by_worker_[w][t.child_frame_id] = t;
        for (const auto& entry : static_by_worker_[w]) all.transforms.push_back(entry.second);
      }
      tf_static_pubs_[w].publish(all);
    }
  }

  std::unique_ptr<TfRouter> router_;
  bool forward_unrouted_ = false;
  std::vector<ros::Publisher> tf_pubs_, tf_static_pubs_;
  std::mutex static_mutex_;
  std::vector<std::map<std::string, geometry_msgs::TransformStamped>> static_by_worker_;
  ros::Subscriber tf_sub_, tf_static_sub_;
  StageDiagnostics diagnostics_;
};

}  // namespace ground_node_localization

PLUGINLIB_EXPORT_CLASS(ground_node_localization::TfDemultiplexerNodelet, nodelet::Nodelet)
