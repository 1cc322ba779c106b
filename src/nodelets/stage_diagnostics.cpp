#include "stage_diagnostics.h"

#include <diagnostic_msgs/DiagnosticStatus.h>

#include <algorithm>

namespace ground_node_localization {

void StageDiagnostics::start(ros::NodeHandle& nh, ros::NodeHandle& private_nh, const std::string& nodelet_name,
                             const std::string& task) {
  updater_.reset(new diagnostic_updater::Updater(nh, private_nh, nodelet_name));
  updater_->setHardwareID("ground_node_localization");
  updater_->add(nodelet_name + ": " + task, this, &StageDiagnostics::produce);
  // force_update, not update: update() waits for the updater's period in ROS time, which stands still
  // while a bag's /clock is paused, and /diagnostics would fall silent.
  timer_ = nh.createWallTimer(ros::WallDuration(1.0), [this](const ros::WallTimerEvent&) { publishNow(); });
}

void StageDiagnostics::publishNow() {
  try {
    if (updater_) updater_->force_update();
  } catch (const std::exception& e) {
    ROS_ERROR_THROTTLE(5.0, "diagnostics could not be published: %s", e.what());
  }
}

void StageDiagnostics::frame(double ms) {
  std::lock_guard<std::mutex> lock(mutex_);
  ++frames_;
  total_ms_ += ms;
  max_ms_ = std::max(max_ms_, ms);
}

void StageDiagnostics::refuse(const std::string& kind, const std::string& message) {
  std::lock_guard<std::mutex> lock(mutex_);
  ++refused_[kind];
  error_ = message;
}

void StageDiagnostics::count(const std::string& event) {
  std::lock_guard<std::mutex> lock(mutex_);
  ++events_[event];
}

void StageDiagnostics::markFix() {
  std::lock_guard<std::mutex> lock(mutex_);
  reports_fix_age_ = true;
  last_fix_ = ros::Time::now();  // sim time when a bag plays
  values_.erase("age of the last absolute fix (s)");
}

void StageDiagnostics::ok() {
  std::lock_guard<std::mutex> lock(mutex_);
  error_.clear();
}

void StageDiagnostics::set(const std::string& key, const std::string& value) {
  std::lock_guard<std::mutex> lock(mutex_);
  values_[key] = value;
}

void StageDiagnostics::setWarning(const std::string& message) {
  std::lock_guard<std::mutex> lock(mutex_);
  warning_ = message;
}

bool StageDiagnostics::setStandingError(const std::string& message) {
  std::lock_guard<std::mutex> lock(mutex_);
  const bool began = standing_error_.empty() && !message.empty();
  standing_error_ = message;
  return began;
}

void StageDiagnostics::total(const std::string& name, long n) {
  std::lock_guard<std::mutex> lock(mutex_);
  totals_[name] += n;
}

void StageDiagnostics::produce(diagnostic_updater::DiagnosticStatusWrapper& status) {
  std::lock_guard<std::mutex> lock(mutex_);
  const ros::WallTime now = ros::WallTime::now();
  const double window_s = std::max(1e-3, (now - last_report_).toSec());
  const double rate_hz = (frames_ - frames_at_last_report_) / window_s;
  const long window_frames = frames_ - frames_at_last_report_;
  // A standing condition (keep_out empty) leads the message: the planner's operator must read it first.
  if (!standing_error_.empty() && !error_.empty())
    status.summary(diagnostic_msgs::DiagnosticStatus::ERROR, standing_error_ + "; latest refused input: " + error_);
  else if (!standing_error_.empty()) status.summary(diagnostic_msgs::DiagnosticStatus::ERROR, standing_error_);
  else if (!error_.empty()) status.summary(diagnostic_msgs::DiagnosticStatus::ERROR, error_);
  else if (frames_ == 0) status.summary(diagnostic_msgs::DiagnosticStatus::WARN, "no input yet");
  else if (window_frames == 0) status.summary(diagnostic_msgs::DiagnosticStatus::WARN, "no input since the last report");
  else if (!warning_.empty()) status.summary(diagnostic_msgs::DiagnosticStatus::WARN, warning_);
  else status.summary(diagnostic_msgs::DiagnosticStatus::OK, "running");
  status.add("input rate (Hz)", rate_hz);
  status.add("frames", frames_);
  status.add("time per frame, mean (ms)", frames_ ? total_ms_ / frames_ : 0.0);
  status.add("time per frame, max (ms)", max_ms_);
  long refused_total = 0;
  for (const auto& r : refused_) {
    status.add("refused: " + r.first, r.second);
    refused_total += r.second;
  }
  status.add("refused inputs", refused_total);
  for (auto& e : events_) {
    status.add(e.first + " rate (Hz)", e.second / window_s);
    e.second = 0;
  }
  if (reports_fix_age_) status.add("age of the last absolute fix (s)", (ros::Time::now() - last_fix_).toSec());
  for (const auto& t : totals_) status.add(t.first, t.second);
  for (const auto& v : values_) status.add(v.first, v.second);
  frames_at_last_report_ = frames_;
  last_report_ = now;
}

}  // namespace ground_node_localization
