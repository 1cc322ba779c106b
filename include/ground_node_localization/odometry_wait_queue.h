// The frames whose vision is done, waiting for the odometry at their stamps, ROS-free.
//
// Visual odometry usually lags the camera by up to a period, so a frame's fusion waits until the
// odometry at its stamp has arrived. The queue keeps the frames in arrival (stamp) order and
// finishes them in that order, so that results leave in stamp order: a frame that needs no odometry
// still waits for the ones before it. A frame stops waiting when the odometry at its stamp is there,
// when the odometry cannot reach it (it does not run, or is already past the stamp without it), or
// `timeout` after it arrived (a steady clock: a stamp ahead of the ROS clock, or a paused /clock,
// must not make it wait for ever). The queue is bounded: past `capacity` the oldest frame goes on
// without odometry.
//
// Thread-safe: frames come from the image callback, serve() runs on the tf listener's thread, the
// timer and the image callback alike. The callbacks run with the queue's lock held, which keeps the
// order; they must not call back into the queue.
#pragma once

#include <chrono>
#include <cstddef>
#include <deque>
#include <functional>
#include <mutex>
#include <utility>

#include "ground_node_localization/pipeline_types.h"

namespace ground_node_localization {

/// What the odometry source says about one stamp.
struct OdometryLookup {
  enum State {
    kAvailable,    ///< base_in_odom holds the odometry at the stamp
    kPending,      ///< the odometry runs and has not reached the stamp yet: worth waiting
    kUnavailable,  ///< no odometry at the stamp will come (none runs, or it went past without it)
  };
  State state = kUnavailable;
  Pose base_in_odom;
};

/// Why a frame left the queue.
enum class QueueExit {
  kReady,       ///< the odometry at its stamp was there, or it needed none
  kUnavailable, ///< no odometry at its stamp will come
  kTimedOut,    ///< it waited `timeout` for the odometry
  kOverflow,    ///< the queue was full: the oldest frame went on without odometry
  kCleared,     ///< clear(): time jumped back, the state was reset
};
inline const char* queueExitName(QueueExit exit) {
  switch (exit) {
    case QueueExit::kReady: return "ready";
    case QueueExit::kUnavailable: return "odometry_unavailable";
    case QueueExit::kTimedOut: return "odometry_timed_out";
    case QueueExit::kOverflow: return "queue_overflow";
    case QueueExit::kCleared: return "cleared";
  }
  return "unknown";
}

template <class Job>
class OdometryWaitQueue {
 public:
  using Clock = std::chrono::steady_clock;
  /// finish(job, have_odometry, base_in_odom, exit)
  using Finish = std::function<void(Job&, bool, const Pose&, QueueExit)>;
  /// lookup(stamp_s) -> what the odometry has at that stamp
  using Lookup = std::function<OdometryLookup(double)>;

  OdometryWaitQueue(std::size_t capacity, double timeout_s, std::function<Clock::time_point()> now = Clock::now)
      : capacity_(capacity < 1 ? 1 : capacity), timeout_(toDuration(timeout_s)), now_(std::move(now)) {}

  void setLimits(std::size_t capacity, double timeout_s) {
    std::lock_guard<std::mutex> lock(mutex_);
    capacity_ = capacity < 1 ? 1 : capacity;
    timeout_ = toDuration(timeout_s);
  }

  /// Appends a frame stamped `stamp_s`; when the queue is full the oldest leaves first (kOverflow).
  void push(Job job, double stamp_s, bool needs_odometry, const Finish& finish) {
    std::lock_guard<std::mutex> lock(mutex_);
    while (entries_.size() >= capacity_) {
      Entry& oldest = entries_.front();
      finish(oldest.job, false, Pose(), QueueExit::kOverflow);
      entries_.pop_front();
    }
    entries_.push_back({std::move(job), stamp_s, needs_odometry, now_()});
  }

  /// Finishes, in order, every frame that need not wait any longer.
  void serve(const Lookup& lookup, const Finish& finish) {
    std::lock_guard<std::mutex> lock(mutex_);
    while (!entries_.empty()) {
      Entry& e = entries_.front();
      if (!e.needs_odometry) {
        finish(e.job, false, Pose(), QueueExit::kReady);
      } else {
        const OdometryLookup odometry = lookup(e.stamp_s);
        if (odometry.state == OdometryLookup::kAvailable) {
          finish(e.job, true, odometry.base_in_odom, QueueExit::kReady);
        } else if (odometry.state == OdometryLookup::kPending && now_() - e.arrived < timeout_) {
          return;  // the odometry at this stamp is still to come
        } else {
          finish(e.job, false, Pose(),
                 odometry.state == OdometryLookup::kPending ? QueueExit::kTimedOut : QueueExit::kUnavailable);
        }
      }
      entries_.pop_front();
    }
  }

  /// Finishes every frame at once (kCleared), in order.
  void clear(const Finish& finish) {
    std::lock_guard<std::mutex> lock(mutex_);
    for (Entry& e : entries_) finish(e.job, false, Pose(), QueueExit::kCleared);
    entries_.clear();
  }

  std::size_t size() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return entries_.size();
  }

 private:
  struct Entry {
    Job job;
    double stamp_s;
    bool needs_odometry;
    Clock::time_point arrived;
  };
  static Clock::duration toDuration(double s) {
    return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s > 0 ? s : 0.0));
  }

  mutable std::mutex mutex_;
  std::deque<Entry> entries_;
  std::size_t capacity_;
  Clock::duration timeout_;
  std::function<Clock::time_point()> now_;
};

}  // namespace ground_node_localization
