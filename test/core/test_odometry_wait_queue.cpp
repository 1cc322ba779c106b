// OdometryWaitQueue: frames leave in order, each once, with the odometry at their stamp when it comes
// in time; a frame stops waiting after the timeout (steady clock), when no odometry will come, or when
// the queue is full. The threaded test runs the queue as the PoseEstimator nodelet does (frames from
// one thread, odometry and serve() from another, a timer from a third); it is the job queue's test
// under ThreadSanitizer (scripts/test --sanitize thread).
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <thread>
#include <vector>

#include "ground_node_localization/odometry_wait_queue.h"

using namespace ground_node_localization;

namespace {

struct Job {
  int index = 0;
};

struct Finished {
  int index;
  bool have_odometry;
  double odometry_x;
  QueueExit exit;
};

// Odometry that has arrived up to `latest_s`; its x reads the stamp (so a test can check which).
OdometryLookup odometryUpTo(double latest_s, double stamp_s) {
  OdometryLookup out;
  if (latest_s < 0) return out;  // none runs
  if (stamp_s <= latest_s) {
    out.state = OdometryLookup::kAvailable;
    out.base_in_odom.translation = {stamp_s, 0, 0};
  } else {
    out.state = OdometryLookup::kPending;
  }
  return out;
}

}  // namespace

TEST(OdometryWaitQueue, WaitsForOdometryAndKeepsOrder) {
  using Clock = OdometryWaitQueue<Job>::Clock;
  Clock::time_point now = Clock::time_point() + std::chrono::seconds(100);
  OdometryWaitQueue<Job> queue(10, 0.2, [&now]() { return now; });
  std::vector<Finished> out;
  const auto finish = [&out](Job& j, bool have, const Pose& p, QueueExit e) {
    out.push_back({j.index, have, p.translation[0], e});
  };
  double latest = 0.95;
  const auto lookup = [&latest](double stamp) { return odometryUpTo(latest, stamp); };
  queue.push({0}, 1.0, true, finish);
  queue.push({1}, 1.1, false, finish);  // needs none, but leaves after frame 0
  queue.serve(lookup, finish);
  EXPECT_TRUE(out.empty());
  EXPECT_EQ(queue.size(), 2u);
  latest = 1.05;
  queue.serve(lookup, finish);
  ASSERT_EQ(out.size(), 2u);
  EXPECT_EQ(out[0].index, 0);
  EXPECT_TRUE(out[0].have_odometry);
  EXPECT_DOUBLE_EQ(out[0].odometry_x, 1.0);
  EXPECT_EQ(out[1].index, 1);
  EXPECT_EQ(out[1].exit, QueueExit::kReady);
  // A frame whose odometry does not come in time leaves after the timeout, without it.
  queue.push({2}, 2.0, true, finish);
  now += std::chrono::milliseconds(150);
  queue.serve(lookup, finish);
  EXPECT_EQ(out.size(), 2u);
  now += std::chrono::milliseconds(60);
  queue.serve(lookup, finish);
  ASSERT_EQ(out.size(), 3u);
  EXPECT_FALSE(out[2].have_odometry);
  EXPECT_EQ(out[2].exit, QueueExit::kTimedOut);
  // No odometry at all: no wait.
  latest = -1;
  queue.push({3}, 3.0, true, finish);
  queue.serve(lookup, finish);
  ASSERT_EQ(out.size(), 4u);
  EXPECT_EQ(out[3].exit, QueueExit::kUnavailable);
}

TEST(OdometryWaitQueue, FullQueueLetsTheOldestGoAndClearFinishesAll) {
  using Clock = OdometryWaitQueue<Job>::Clock;
  Clock::time_point now;
  OdometryWaitQueue<Job> queue(3, 0.2, [&now]() { return now; });
  std::vector<Finished> out;
  const auto finish = [&out](Job& j, bool have, const Pose& p, QueueExit e) {
    out.push_back({j.index, have, p.translation[0], e});
  };
  for (int i = 0; i < 5; ++i) queue.push({i}, 10.0 + i, true, finish);
  ASSERT_EQ(out.size(), 2u);
  EXPECT_EQ(out[0].index, 0);
  EXPECT_EQ(out[0].exit, QueueExit::kOverflow);
  EXPECT_EQ(out[1].index, 1);
  EXPECT_EQ(queue.size(), 3u);
  queue.clear(finish);
  ASSERT_EQ(out.size(), 5u);
  for (int i = 2; i < 5; ++i) EXPECT_EQ(out[i].index, i);
  EXPECT_EQ(out[4].exit, QueueExit::kCleared);
  EXPECT_EQ(queue.size(), 0u);
  queue.setLimits(1, 0.2);
  queue.push({5}, 20.0, true, finish);
  queue.push({6}, 21.0, true, finish);
  EXPECT_EQ(out.back().index, 5);
  EXPECT_EQ(queue.size(), 1u);
}

// Frames from one thread at "15 Hz", odometry from another that lags them and serves the queue on
// every sample, and a "timer" thread that serves it too: every frame leaves exactly once, in order,
// and with the odometry at its own stamp when it came in time.
TEST(OdometryWaitQueue, ThreadsAsInTheNodelet) {
  constexpr int kFrames = 3000;
  OdometryWaitQueue<Job> queue(30, 0.5);
  std::mutex out_mutex;  // finish runs under the queue's lock; this guards the results for the checks
  std::vector<Finished> out;
  const auto finish = [&](Job& j, bool have, const Pose& p, QueueExit e) {
    std::lock_guard<std::mutex> lock(out_mutex);
    out.push_back({j.index, have, p.translation[0], e});
  };
  std::atomic<double> latest_odometry{0.0};  // runs from the start: frames ahead of it wait
  const auto lookup = [&](double stamp) { return odometryUpTo(latest_odometry.load(), stamp); };
  std::atomic<bool> done{false};
  std::thread odometry([&]() {
    for (int i = 0; i <= 2 * kFrames + 4; ++i) {
      latest_odometry = 0.5 * i;  // twice the frame rate
      queue.serve(lookup, finish);
      if (i % 64 == 0) std::this_thread::yield();
    }
    done = true;
  });
  std::thread timer([&]() {
    while (!done) {
      queue.serve(lookup, finish);
      std::this_thread::sleep_for(std::chrono::microseconds(200));
    }
  });
  for (int i = 0; i < kFrames; ++i) {
    queue.push({i}, static_cast<double>(i), i % 7 != 0, finish);
    queue.serve(lookup, finish);
  }
  odometry.join();
  timer.join();
  queue.serve(lookup, finish);
  std::lock_guard<std::mutex> lock(out_mutex);
  ASSERT_EQ(out.size(), static_cast<std::size_t>(kFrames));
  int with_odometry = 0, without = 0;
  for (int i = 0; i < kFrames; ++i) {
    ASSERT_EQ(out[i].index, i) << "out of order";
    const bool needed = i % 7 != 0;
    if (out[i].have_odometry) {
      EXPECT_TRUE(needed);
      EXPECT_DOUBLE_EQ(out[i].odometry_x, static_cast<double>(i)) << "another stamp's odometry";
      EXPECT_EQ(out[i].exit, QueueExit::kReady);
      ++with_odometry;
    } else if (needed) {
      // How many go without depends on the threads' timing; that each says why does not.
      EXPECT_NE(out[i].exit, QueueExit::kReady) << "frame " << i << " needed odometry and left without, 'ready'";
      ++without;
    }
  }
  EXPECT_GT(with_odometry, 0);
  std::printf("%d frames finished with their odometry, %d that needed it without\n", with_odometry, without);
}
