// Diagnostics shared by the pipeline's stage nodelets: input rate, time per frame, refused
// inputs by kind, the last problem and what to do about it. Thread-safe; the status goes out on
// /diagnostics every second of wall time (also while a paused /clock stops sim time), and at once on
// publishNow().
#pragma once

#include <diagnostic_updater/diagnostic_updater.h>
#include <ros/ros.h>

#include <map>
#include <memory>
#include <mutex>
#include <string>

namespace ground_node_localization {

class StageDiagnostics {
 public:
  /// Publishes one status named "<nodelet_name>: <task>" on /diagnostics, updated every second.
  void start(ros::NodeHandle& nh, ros::NodeHandle& private_nh, const std::string& nodelet_name,
             const std::string& task);
  /// Stops the updates (before the owner's members go away).
  void stop() { timer_.stop(); }
  /// Publishes the status now (a safety-relevant change must not wait for the next 1 s report).
  void publishNow();

  /// A frame was processed (or refused) in `ms` milliseconds.
  void frame(double ms);
  /// An input was refused: `kind` is a short key (e.g. "unsupported_encoding"), `message` the
  /// full text shown as the latest problem. ERROR level until a good frame arrives.
  void refuse(const std::string& kind, const std::string& message);
  /// A good frame after refusals clears the error level (the counts stay).
  void ok();
  /// Counts an event (e.g. "fix"); the status shows "<event> rate (Hz)" over the last report window.
  void count(const std::string& event);
  /// Marks the wall time of the latest absolute fix; the status shows its age ("never" before one).
  void markFix();
  /// Adds a value shown with the status (e.g. "decode success ratio").
  void set(const std::string& key, const std::string& value);
  void setWarning(const std::string& message);
  /// A standing condition (not a refused input, so ok() does not clear it): while set, the status is
  /// ERROR with this message (e.g. "keep_out empty: ..."); an empty message clears it. True when the
  /// condition began with this call (it was clear before).
  bool setStandingError(const std::string& message);
  /// Adds `n` to a counter shown as "<name>" (totals since start, e.g. misreads held back).
  void total(const std::string& name, long n = 1);

 private:
  void produce(diagnostic_updater::DiagnosticStatusWrapper& status);

  std::unique_ptr<diagnostic_updater::Updater> updater_;
  ros::WallTimer timer_;
  std::mutex mutex_;
  long frames_ = 0;
  long frames_at_last_report_ = 0;
  ros::WallTime last_report_ = ros::WallTime::now();
  double total_ms_ = 0.0, max_ms_ = 0.0;
  std::map<std::string, long> refused_;
  std::map<std::string, long> events_;  // counted since the last report
  bool reports_fix_age_ = false;
  ros::Time last_fix_;
  std::map<std::string, std::string> values_;
  std::map<std::string, long> totals_;
  std::string error_, warning_, standing_error_;
};

}  // namespace ground_node_localization
