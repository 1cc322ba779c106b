// KeepOutFleet: every expected worker is reported, with its validity and the reason; a silent,
// stale, never-heard, mis-framed or malformed worker is UNKNOWN, never dropped.
#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>

#include "ground_node_localization/keep_out_fleet.h"

using namespace ground_node_localization;

namespace {

constexpr double kTfPeriodS = 1.0 / 30.0;  // the default tf_rate

KeepOutZone circleAt(double x, double y, double stamp_s, const std::string& frame = "map") {
  KeepOutZone zone;
  zone.stamp_s = stamp_s;
  zone.frame_id = frame;
  for (int i = 0; i < 16; ++i)
    zone.points.push_back({x + 0.6 * std::cos(i * M_PI / 8), y + 0.6 * std::sin(i * M_PI / 8), 0.0});
  return zone;
}

KeepOutZone emptyZone(double stamp_s) {
  KeepOutZone zone;
  zone.stamp_s = stamp_s;
  zone.frame_id = "map";
  return zone;
}

}  // namespace

TEST(KeepOutFleet, EveryExpectedWorkerIsListedInOrderAndNeverHeardIsUnknown) {
  const KeepOutFleet fleet({"worker_03", "worker_01", "worker_02"}, KeepOutFleetParams());
  const std::vector<WorkerKeepOut> status = fleet.status(100.0);
  ASSERT_EQ(status.size(), 3u);
  EXPECT_EQ(status[0].worker, "worker_03");
  EXPECT_EQ(status[1].worker, "worker_01");
  EXPECT_EQ(status[2].worker, "worker_02");
  for (const WorkerKeepOut& w : status) {
    EXPECT_EQ(w.state, KeepOutState::kUnknown);
    EXPECT_FALSE(w.heard);
    EXPECT_EQ(w.silent_s, -1.0);
    EXPECT_NE(w.reason.find("never heard"), std::string::npos) << w.reason;
    EXPECT_TRUE(w.zone.points.empty());
  }
  EXPECT_EQ(fleet.indexOf("worker_02"), 2);
  EXPECT_EQ(fleet.indexOf("worker_09"), -1);
}

TEST(KeepOutFleet, FreshZoneIsValidWithItsPolygonAndOthersStayUnknown) {
  KeepOutFleet fleet({"worker_01", "worker_02"}, KeepOutFleetParams());
  fleet.receiveZone(0, circleAt(3.0, 4.0, 10.0), 10.001);
  const std::vector<WorkerKeepOut> status = fleet.status(10.01);
  EXPECT_EQ(status[0].state, KeepOutState::kValid);
  EXPECT_TRUE(status[0].reason.empty()) << status[0].reason;
  EXPECT_EQ(status[0].zone.points.size(), 16u);
  EXPECT_NEAR(status[0].zone.points[0][0], 3.6, 1e-12);
  EXPECT_NEAR(status[0].silent_s, 0.009, 1e-9);
  EXPECT_EQ(status[1].state, KeepOutState::kUnknown);
}

TEST(KeepOutFleet, SilentLongerThanTwoTfPeriodsIsUnknownJustBeforeIsValid) {
  KeepOutFleet fleet({"worker_01"}, KeepOutFleetParams());
  fleet.receiveZone(0, circleAt(0, 0, 10.0), 10.0);
  EXPECT_EQ(fleet.status(10.0 + 2 * kTfPeriodS - 1e-6)[0].state, KeepOutState::kValid);
  const WorkerKeepOut silent = fleet.status(10.0 + 2 * kTfPeriodS + 1e-6)[0];
  EXPECT_EQ(silent.state, KeepOutState::kUnknown);
  EXPECT_NE(silent.reason.find("silent for"), std::string::npos) << silent.reason;
  EXPECT_TRUE(silent.zone.points.empty());  // the stale polygon is not handed on
  EXPECT_TRUE(silent.heard);
  // The threshold follows the parameters: 3 periods of 10 Hz.
  KeepOutFleetParams slow;
  slow.tf_rate_hz = 10.0;
  slow.silent_periods = 3.0;
  KeepOutFleet slow_fleet({"worker_01"}, slow);
  slow_fleet.receiveZone(0, circleAt(0, 0, 10.0), 10.0);
  EXPECT_EQ(slow_fleet.status(10.299)[0].state, KeepOutState::kValid);
  EXPECT_EQ(slow_fleet.status(10.301)[0].state, KeepOutState::kUnknown);
}

TEST(KeepOutFleet, StaleOrFutureStampIsUnknown) {
  KeepOutFleet fleet({"worker_01"}, KeepOutFleetParams());
  // Arrives now but describes 2 tf periods + transform_tolerance (0.1 s) + 10 ms ago.
  const double now = 20.0;
  fleet.receiveZone(0, circleAt(0, 0, now - 2 * kTfPeriodS - 0.1 - 0.01), now);
  WorkerKeepOut w = fleet.status(now)[0];
  EXPECT_EQ(w.state, KeepOutState::kUnknown);
  EXPECT_NE(w.reason.find("stale"), std::string::npos) << w.reason;
  fleet.receiveZone(0, circleAt(0, 0, now - 2 * kTfPeriodS - 0.1 + 0.01), now);
  EXPECT_EQ(fleet.status(now)[0].state, KeepOutState::kValid);
  fleet.receiveZone(0, circleAt(0, 0, now + 0.11), now);
  w = fleet.status(now)[0];
  EXPECT_EQ(w.state, KeepOutState::kUnknown);
  EXPECT_NE(w.reason.find("future"), std::string::npos) << w.reason;
}

TEST(KeepOutFleet, EmptyZoneIsEmptyWithTheWorkersOwnReasonWhileFresh) {
  KeepOutFleet fleet({"worker_01"}, KeepOutFleetParams());
  fleet.receiveZone(0, emptyZone(5.0), 5.0);
  WorkerKeepOut w = fleet.status(5.01)[0];
  EXPECT_EQ(w.state, KeepOutState::kEmpty);
  EXPECT_NE(w.reason.find("not reported"), std::string::npos) << w.reason;
  fleet.receiveReason(0, "empty: fix_too_old", 5.0);
  w = fleet.status(5.01)[0];
  EXPECT_EQ(w.state, KeepOutState::kEmpty);
  EXPECT_EQ(w.reason, "keep_out empty: fix_too_old");
  // A reason older than reason_max_age (5 s) is no longer quoted.
  fleet.receiveZone(0, emptyZone(10.1), 10.1);
  w = fleet.status(10.11)[0];
  EXPECT_EQ(w.state, KeepOutState::kEmpty);
  EXPECT_EQ(w.reason.find("fix_too_old"), std::string::npos) << w.reason;
  // "valid" from diagnostics is never quoted as the reason of an empty zone.
  fleet.receiveReason(0, "valid", 10.1);
  EXPECT_EQ(fleet.status(10.11)[0].reason.find("valid"), std::string::npos);
}

TEST(KeepOutFleet, WrongFrameOrMalformedPolygonIsUnknown) {
  KeepOutFleet fleet({"worker_01"}, KeepOutFleetParams());
  fleet.receiveZone(0, circleAt(0, 0, 1.0, "worker_02/odom"), 1.0);
  WorkerKeepOut w = fleet.status(1.0)[0];
  EXPECT_EQ(w.state, KeepOutState::kUnknown);
  EXPECT_NE(w.reason.find("worker_02/odom"), std::string::npos) << w.reason;
  KeepOutZone two_points = circleAt(0, 0, 1.0);
  two_points.points.resize(2);
  fleet.receiveZone(0, two_points, 1.0);
  EXPECT_EQ(fleet.status(1.0)[0].state, KeepOutState::kUnknown);
  KeepOutZone nan_point = circleAt(0, 0, 1.0);
  nan_point.points[3][1] = std::nan("");
  fleet.receiveZone(0, nan_point, 1.0);
  w = fleet.status(1.0)[0];
  EXPECT_EQ(w.state, KeepOutState::kUnknown);
  EXPECT_NE(w.reason.find("malformed"), std::string::npos) << w.reason;
  // map_frame empty: any frame is taken.
  KeepOutFleetParams any_frame;
  any_frame.map_frame = "";
  KeepOutFleet relaxed({"worker_01"}, any_frame);
  relaxed.receiveZone(0, circleAt(0, 0, 1.0, "warehouse"), 1.0);
  EXPECT_EQ(relaxed.status(1.0)[0].state, KeepOutState::kValid);
}

TEST(KeepOutFleet, TimeBackwardsIsUnknownAndResetForgets) {
  KeepOutFleet fleet({"worker_01"}, KeepOutFleetParams());
  fleet.receiveZone(0, circleAt(0, 0, 50.0), 50.0);
  WorkerKeepOut w = fleet.status(10.0)[0];  // the clock jumped back 40 s
  EXPECT_EQ(w.state, KeepOutState::kUnknown);
  EXPECT_NE(w.reason.find("backwards"), std::string::npos) << w.reason;
  fleet.reset();
  w = fleet.status(10.0)[0];
  EXPECT_FALSE(w.heard);
  EXPECT_NE(w.reason.find("never heard"), std::string::npos);
}

TEST(KeepOutFleet, RefusesBadListsAndParameters) {
  EXPECT_THROW(KeepOutFleet({}, KeepOutFleetParams()), std::invalid_argument);
  EXPECT_THROW(KeepOutFleet({"worker_01", "worker_01"}, KeepOutFleetParams()), std::invalid_argument);
  EXPECT_THROW(KeepOutFleet({""}, KeepOutFleetParams()), std::invalid_argument);
  KeepOutFleetParams bad;
  bad.silent_periods = 0.5;
  EXPECT_NE(bad.validate().find("silent_periods"), std::string::npos);
  EXPECT_THROW(KeepOutFleet({"worker_01"}, bad), std::invalid_argument);
  bad = KeepOutFleetParams();
  bad.tf_rate_hz = 0;
  EXPECT_NE(bad.validate().find("tf_rate"), std::string::npos);
  EXPECT_TRUE(KeepOutFleetParams().validate().empty());
}
