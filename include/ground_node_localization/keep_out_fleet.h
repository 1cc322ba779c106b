// The planner's view of a fleet of workers' keep-out zones (ROS-free; KeepOutAggregator is the
// nodelet over it). Each worker's pipeline publishes ground_node/keep_out at its tf rate; the
// aggregator reports every expected worker in one message, and a worker it cannot vouch for is
// UNKNOWN with the reason, never left out: a planner that only saw the zones it got would route
// robots through a worker whose pipeline had died.
#pragma once

#include <array>
#include <cstddef>
#include <string>
#include <vector>

namespace ground_node_localization {

struct KeepOutFleetParams {
  /// The workers' keep_out rate (their pipelines' tf_rate), Hz.
  double tf_rate_hz = 30.0;
  /// A worker whose latest keep_out arrived more than this many tf periods ago is UNKNOWN (silent).
  double silent_periods = 2.0;
  /// The workers' transform_tolerance, s: a zone stamped more than silent_periods tf periods plus this
  /// before now is UNKNOWN (stale: delayed on the way), one stamped more than this after now too
  /// (the clocks of the worker and the planner disagree).
  double transform_tolerance_s = 0.1;
  /// The frame every zone must be in ("map"); a zone in another frame is UNKNOWN. Empty: any frame.
  std::string map_frame = "map";
  /// A worker's own reason for an empty zone (from its /diagnostics) is quoted while it is at most this old, s.
  double reason_max_age_s = 5.0;

  double silenceTimeoutS() const { return silent_periods / tf_rate_hz; }
  /// Empty when valid, else names the bad parameter and its value.
  std::string validate() const;
};

/// One keep_out message of a worker as received.
struct KeepOutZone {
  double stamp_s = 0;                           ///< header stamp
  std::string frame_id;
  std::vector<std::array<double, 3>> points;    ///< the polygon, metres; empty: nothing to trust
};

enum class KeepOutState { kValid = 0, kEmpty = 1, kUnknown = 2 };
const char* keepOutStateName(KeepOutState state);

/// What the planner gets for one worker.
struct WorkerKeepOut {
  std::string worker;
  KeepOutState state = KeepOutState::kUnknown;
  std::string reason;          ///< empty when valid
  bool heard = false;          ///< a keep_out ever arrived
  double received_s = 0;       ///< when the latest arrived
  double silent_s = -1;        ///< now - received_s; -1: never heard
  KeepOutZone zone;            ///< the latest as received; points cleared unless valid
};

class KeepOutFleet {
 public:
  /// Throws std::invalid_argument on an empty list, an empty or duplicate name, or invalid parameters.
  KeepOutFleet(const std::vector<std::string>& workers, const KeepOutFleetParams& params);

  const std::vector<std::string>& workers() const { return workers_; }
  const KeepOutFleetParams& params() const { return params_; }
  /// Index of `worker` in workers(), -1 when not expected.
  int indexOf(const std::string& worker) const;

  /// A keep_out of worker `index` arrived at `received_s` (the aggregator's clock).
  void receiveZone(std::size_t index, const KeepOutZone& zone, double received_s);
  /// The worker's own diagnostics value of its zone ("valid" or "empty: <reason>") at `received_s`.
  void receiveReason(std::size_t index, const std::string& keep_out_value, double received_s);
  /// Every expected worker's state at `now_s`, in workers() order.
  std::vector<WorkerKeepOut> status(double now_s) const;
  /// Forgets everything heard (time went backwards: a bag restarted, sim time reset).
  void reset();

 private:
  struct Heard {
    bool zone = false;
    KeepOutZone latest;
    double received_s = 0;
    std::string reason;      ///< worker's own, from its diagnostics
    double reason_s = -1;
  };
  WorkerKeepOut judge(std::size_t index, double now_s) const;

  std::vector<std::string> workers_;
  KeepOutFleetParams params_;
  std::vector<Heard> heard_;
};

}  // namespace ground_node_localization
