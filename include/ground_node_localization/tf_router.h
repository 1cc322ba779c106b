// Which worker a transform belongs to, by the prefix of its child frame (ROS-free; the
// TfDemultiplexer nodelet is the ROS layer). In one ROS graph every worn device prefixes its frames
// with its namespace (worker_07/odom, worker_07/vest, worker_07/down_camera_optical), and `map` is
// shared. A transform is routed by its child frame: each frame has one parent, so the child names
// whose tree the edge belongs to, also for the shared root (map -> worker_07/odom is worker_07's).
#pragma once

#include <string>
#include <unordered_map>
#include <vector>

namespace ground_node_localization {

class TfRouter {
 public:
  /// `workers`: the frame prefixes (= namespaces) of the expected workers, e.g. {"worker_01", "worker_07"}.
  /// Throws std::invalid_argument on an empty list, an empty name, a name with '/' or a duplicate.
  explicit TfRouter(const std::vector<std::string>& workers);

  const std::vector<std::string>& workers() const { return workers_; }
  /// Index of the worker whose frame `child_frame_id` is ("worker_07/vest" or tf1-style "/worker_07/vest"),
  /// -1 for a frame of no expected worker (shared frames, other devices). One hash lookup of the
  /// text before the first '/': the demultiplexer does this for every transform of the fleet.
  int route(const std::string& child_frame_id) const;

 private:
  std::vector<std::string> workers_;
  std::unordered_map<std::string, int> index_by_prefix_;
};

}  // namespace ground_node_localization
