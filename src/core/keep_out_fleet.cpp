#include "ground_node_localization/keep_out_fleet.h"

#include <cmath>
#include <cstdio>
#include <set>
#include <stdexcept>

namespace ground_node_localization {

namespace {

std::string seconds(double s) {
  char text[32];
  std::snprintf(text, sizeof(text), "%.3f s", s);
  return text;
}

}  // namespace

std::string KeepOutFleetParams::validate() const {
  char text[160];
  if (!(tf_rate_hz > 0 && tf_rate_hz <= 1000)) {
    std::snprintf(text, sizeof(text), "tf_rate = %g (must be in (0, 1000] Hz)", tf_rate_hz);
    return text;
  }
  if (!(silent_periods >= 1 && silent_periods <= 100)) {
    std::snprintf(text, sizeof(text), "silent_periods = %g (must be in [1, 100] tf periods)", silent_periods);
    return text;
  }
  if (!(transform_tolerance_s >= 0 && transform_tolerance_s <= 10)) {
    std::snprintf(text, sizeof(text), "transform_tolerance = %g (must be in [0, 10] s)", transform_tolerance_s);
    return text;
  }
  if (!(reason_max_age_s >= 0 && reason_max_age_s <= 3600)) {
    std::snprintf(text, sizeof(text), "reason_max_age = %g (must be in [0, 3600] s)", reason_max_age_s);
    return text;
  }
  return "";
}

const char* keepOutStateName(KeepOutState state) {
  switch (state) {
    case KeepOutState::kValid: return "VALID";
    case KeepOutState::kEmpty: return "EMPTY";
    case KeepOutState::kUnknown: return "UNKNOWN";
  }
  return "UNKNOWN";
}

KeepOutFleet::KeepOutFleet(const std::vector<std::string>& workers, const KeepOutFleetParams& params)
    : workers_(workers), params_(params), heard_(workers.size()) {
  if (workers_.empty()) throw std::invalid_argument("the list of expected workers is empty");
  std::set<std::string> seen;
  for (const std::string& w : workers_) {
    if (w.empty()) throw std::invalid_argument("a worker name is empty");
    if (!seen.insert(w).second) throw std::invalid_argument("worker '" + w + "' is listed twice");
  }
  const std::string invalid = params_.validate();
  if (!invalid.empty()) throw std::invalid_argument("parameter out of range: " + invalid);
}

int KeepOutFleet::indexOf(const std::string& worker) const {
  for (std::size_t i = 0; i < workers_.size(); ++i)
    if (workers_[i] == worker) return static_cast<int>(i);
  return -1;
}

void KeepOutFleet::receiveZone(std::size_t index, const KeepOutZone& zone, double received_s) {
  Heard& h = heard_.at(index);
  h.zone = true;
  h.latest = zone;
  h.received_s = received_s;
}

void KeepOutFleet::receiveReason(std::size_t index, const std::string& keep_out_value, double received_s) {
  Heard& h = heard_.at(index);
  h.reason = keep_out_value;
  h.reason_s = received_s;
}

void KeepOutFleet::reset() { heard_.assign(workers_.size(), Heard()); }

std::vector<WorkerKeepOut> KeepOutFleet::status(double now_s) const {
  std::vector<WorkerKeepOut> out;
  out.reserve(workers_.size());
  for (std::size_t i = 0; i < workers_.size(); ++i) out.push_back(judge(i, now_s));
  return out;
}

WorkerKeepOut KeepOutFleet::judge(std::size_t index, double now_s) const {
  const Heard& h = heard_[index];
  WorkerKeepOut w;
  w.worker = workers_[index];
  w.heard = h.zone;
  if (!h.zone) {
    w.reason = "never heard: no " + w.worker + "/ground_node/keep_out since the aggregator started (is its pipeline running?)";
    return w;
  }
  w.received_s = h.received_s;
  w.silent_s = now_s - h.received_s;
  w.zone = h.latest;
  w.zone.points.clear();  // given back only when valid
  const KeepOutZone& z = h.latest;
  const double period_s = 1.0 / params_.tf_rate_hz;
  char periods[32];
  std::snprintf(periods, sizeof(periods), "%g", params_.silent_periods);
  if (w.silent_s < -params_.transform_tolerance_s) {
    w.reason = "time went backwards: the latest keep_out arrived " + seconds(-w.silent_s) + " in the future";
    return w;
  }
  if (w.silent_s > params_.silenceTimeoutS()) {
    w.reason = "silent for " + seconds(w.silent_s) + " (more than " + periods +
               " tf periods): its pipeline or its link is down";
    return w;
  }
  const double stamp_age_s = now_s - z.stamp_s;
  if (stamp_age_s > params_.silent_periods * period_s + params_.transform_tolerance_s) {
    w.reason = "stale: the zone is stamped " + seconds(stamp_age_s) + " ago (delayed on the way, or clocks disagree)";
    return w;
  }
  if (stamp_age_s < -params_.transform_tolerance_s) {
    w.reason = "stamped " + seconds(-stamp_age_s) + " in the future: the worker's and the planner's clocks disagree";
    return w;
  }
  if (!params_.map_frame.empty() && z.frame_id != params_.map_frame) {
    w.reason = "zone in frame '" + z.frame_id + "', expected '" + params_.map_frame + "' (map_frame of the pipeline)";
    return w;
  }
  if (z.points.empty()) {
    w.state = KeepOutState::kEmpty;
    const bool fresh_reason = h.reason_s >= 0 && now_s - h.reason_s <= params_.reason_max_age_s &&
                              h.reason.rfind("empty", 0) == 0;
    w.reason = fresh_reason ? "keep_out " + h.reason
                            : "keep_out empty: the pipeline has no trusted pose (reason not reported on /diagnostics yet)";
    return w;
  }
  bool finite = z.points.size() >= 3;
  for (const auto& p : z.points) finite = finite && std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]);
  if (!finite) {
    w.reason = "malformed zone (" + std::to_string(z.points.size()) + " points, or a non-finite one)";
    return w;
  }
  w.state = KeepOutState::kValid;
  w.zone.points = z.points;
  return w;
}

}  // namespace ground_node_localization
