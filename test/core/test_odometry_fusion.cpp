// OdometryFusion on synthetic walks with the drift of ground-node.md (2 % scale, 0.3 deg/sqrt(s)).
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "ground_node_localization/odometry_fusion.h"

using namespace ground_node_localization;

namespace {

// A walk at 1.2 m/s with turns, and an odometry that drifts as the spec says.
struct SyntheticWalk {
  std::vector<double> t;
  std::vector<Pose2D> truth, odom;
  std::vector<double> path;

  SyntheticWalk(unsigned seed, double duration_s, double scale_error) {
    std::mt19937 rng(seed);
    std::normal_distribution<double> n01;
    const double dt = 1.0 / 30.0, q = 0.3 * M_PI / 180.0;
    Pose2D x{2.0, 1.0, 0.3}, o{-5.0, 3.0, 1.0};  // the odometry's frame is anywhere
    double heading_error = 0.0, travelled = 0.0;
    for (double time = 0; time <= duration_s; time += dt) {
      t.push_back(time);
      truth.push_back(x);
      odom.push_back(o);
      path.push_back(travelled);
      const double speed = 1.2, turn = 0.4 * std::sin(0.3 * time);
      const Pose2D step{speed * dt, 0.0, turn * dt};
      x = x.compose(step);
      heading_error += q * std::sqrt(dt) * n01(rng);
      const Pose2D measured{step.x * (1 + scale_error), step.y, step.yaw + q * std::sqrt(dt) * n01(rng)};
      o = o.compose(measured);
      travelled += speed * dt * (1 + scale_error);
    }
  }
};

cv::Matx33d fixCovariance(double position_m, double yaw_rad) {
  return cv::Matx33d(position_m * position_m, 0, 0, 0, position_m * position_m, 0, 0, 0, yaw_rad * yaw_rad);
}

Pose2D noisy(const Pose2D& p, std::mt19937& rng, double position_m, double yaw_rad) {
  std::normal_distribution<double> n01;
  return {p.x + position_m * n01(rng), p.y + position_m * n01(rng), p.yaw + yaw_rad * n01(rng)};
}

}  // namespace

TEST(Pose2D, ComposeAndInverse) {
  const Pose2D a{1.0, 2.0, 0.7}, b{-0.3, 0.5, -2.0};
  const Pose2D ab = a.compose(b);
  const Pose2D back = a.inverse().compose(ab);
  EXPECT_NEAR(back.x, b.x, 1e-12);
  EXPECT_NEAR(back.y, b.y, 1e-12);
  EXPECT_NEAR(back.yaw, b.yaw, 1e-12);
}

// Between fixes the predicted pose drifts away from the truth no faster than its covariance says:
// the normalized error squared of the position, over many walks, averages near its dimension (2).
TEST(OdometryFusion, PredictionCovarianceIsHonest) {
  double nees_sum = 0.0;
  int samples = 0;
  for (unsigned seed = 1; seed <= 60; ++seed) {
    const double scale = (seed % 2 ? 1 : -1) * 0.02;  // the spec's worst case, either sign
    SyntheticWalk walk(seed, 12.0, scale);
    OdometryFusion fusion;
    const cv::Matx33d r = fixCovariance(0.003, 0.2 * M_PI / 180);
    fusion.addFix(walk.t[0], walk.truth[0], r, walk.odom[0], walk.path[0]);
    for (std::size_t i = 30; i < walk.t.size(); i += 30) {
      const Prediction p = fusion.predict(walk.t[i], walk.odom[i], walk.path[i]);
      ASSERT_TRUE(p.valid);
      const cv::Vec2d e(p.base_in_map.x - walk.truth[i].x, p.base_in_map.y - walk.truth[i].y);
      const cv::Matx22d c(p.covariance(0, 0), p.covariance(0, 1), p.covariance(1, 0), p.covariance(1, 1));
      nees_sum += (e.t() * c.inv() * e)(0);
      ++samples;
    }
  }
  const double nees = nees_sum / samples;
  std::printf("[ measured ] mean position NEES between fixes %.2f over %d predictions (dimension 2)\n", nees, samples);
  EXPECT_GT(nees, 0.5);
  EXPECT_LT(nees, 4.0);
}

// Fixes whose error has a recurring part (the node's survey and the mount: the same on every fix of a
// node) and an independent part (pixel noise), at 30 Hz while walking past one node after another for
// 1 s each. The fused pose's error, judged by anchorErrorCovariance, has a NEES/2 near 1; by the
// filter's own covariance, which averages the recurring part away, far more; by the fix's covariance,
// which ignores the averaging, less.
TEST(OdometryFusion, ErrorCovarianceOfTheFusedPoseIsHonest) {
  const double independent_m = 0.003, recurring_m = 0.004, independent_rad = 0.003, recurring_rad = 0.003;
  const cv::Matx33d independent = fixCovariance(independent_m, independent_rad);
  const cv::Matx33d recurring = fixCovariance(recurring_m, recurring_rad);
  double honest = 0, filter = 0, fix = 0;
  int samples = 0;
  std::normal_distribution<double> n01;
  for (unsigned seed = 1; seed <= 40; ++seed) {
    SyntheticWalk walk(seed, 10.0, 0.0);
    std::mt19937 rng(1000 + seed);
    OdometryFusion fusion;
    Pose2D node_error;
    for (std::size_t i = 0; i < walk.t.size(); ++i) {
      if (i % 30 == 0) node_error = {recurring_m * n01(rng), recurring_m * n01(rng), recurring_rad * n01(rng)};
      Pose2D measured = noisy(walk.truth[i], rng, independent_m, independent_rad);
      measured.x += node_error.x, measured.y += node_error.y, measured.yaw += node_error.yaw;
      fusion.addFix(walk.t[i], measured, independent + recurring, walk.odom[i], walk.path[i], -1, recurring);
      if (i < 30) continue;  // judged once the fusion has run
      const Pose2D& a = fusion.anchorPose();
      const cv::Vec2d e(a.x - walk.truth[i].x, a.y - walk.truth[i].y);
      auto nees2 = [&](const cv::Matx33d& c) {
        return (e.t() * cv::Matx22d(c(0, 0), c(0, 1), c(1, 0), c(1, 1)).inv() * e)(0) / 2.0;
      };
      honest += nees2(fusion.anchorErrorCovariance());
      filter += nees2(fusion.anchorCovariance());
      fix += nees2(independent + recurring);
      ++samples;
    }
  }
  honest /= samples, filter /= samples, fix /= samples;
  std::printf("[ measured ] NEES/2 of the fused pose over %d fixes: error covariance %.2f, filter's %.2f, fix's %.2f\n",
              samples, honest, filter, fix);
  EXPECT_GT(honest, 0.5);
  EXPECT_LT(honest, 2.0);
  EXPECT_GT(filter, 2.0);
  EXPECT_LT(fix, 0.8);
}

TEST(OdometryFusion, FixesKeepThePoseCloseAndTheGrowthBounded) {
  SyntheticWalk walk(7, 30.0, 0.02);
  OdometryFusion fusion;
  std::mt19937 rng(1);
  const cv::Matx33d r = fixCovariance(0.004, 0.3 * M_PI / 180);
  double worst = 0.0;
  for (std::size_t i = 0; i < walk.t.size(); ++i) {
    if (i % 45 == 0) {
      const FixVerdict v = fusion.addFix(walk.t[i], noisy(walk.truth[i], rng, 0.004, 0.3 * M_PI / 180), r,
                                         walk.odom[i], walk.path[i]);
      EXPECT_TRUE(v == FixVerdict::kFused || (i == 0 && v == FixVerdict::kInitialised)) << verdictName(v) << " at " << i;
    }
    const Prediction p = fusion.predict(walk.t[i], walk.odom[i], walk.path[i]);
    const double e = std::hypot(p.base_in_map.x - walk.truth[i].x, p.base_in_map.y - walk.truth[i].y);
    worst = std::max(worst, e);
    EXPECT_LT(e, 4.0 * p.position_sigma_m() + 0.005) << "at t = " << walk.t[i];
  }
  std::printf("[ measured ] worst position error with a fix every 1.5 s: %.4f m\n", worst);
  EXPECT_LT(worst, 0.06);
}

// A well-formed payload of the wrong node gives a fix metres away: it is held back, not fused.
TEST(OdometryFusion, PlantedMisreadDoesNotMoveThePose) {
  SyntheticWalk walk(3, 10.0, -0.02);
  OdometryFusion fusion;
  const cv::Matx33d r = fixCovariance(0.004, 0.3 * M_PI / 180);
  fusion.addFix(walk.t[0], walk.truth[0], r, walk.odom[0], walk.path[0]);
  fusion.addFix(walk.t[30], walk.truth[30], r, walk.odom[30], walk.path[30]);
  const Pose2D before = fusion.mapToOdom();
  Pose2D wrong = walk.truth[60];
  wrong.x += 1.2;  // the neighbouring node's position
  EXPECT_EQ(fusion.addFix(walk.t[60], wrong, r, walk.odom[60], walk.path[60]), FixVerdict::kDoubtful);
  const Pose2D after = fusion.mapToOdom();
  EXPECT_DOUBLE_EQ(after.x, before.x);
  EXPECT_DOUBLE_EQ(after.yaw, before.yaw);
  EXPECT_EQ(fusion.addFix(walk.t[90], walk.truth[90], r, walk.odom[90], walk.path[90]), FixVerdict::kFused);
}

// When the odometry itself jumped, consistent fixes that all disagree with it restart the fusion.
TEST(OdometryFusion, ConsistentFixesRecoverFromAJump) {
  SyntheticWalk walk(4, 10.0, 0.0);
  OdometryFusion fusion;
  const cv::Matx33d r = fixCovariance(0.004, 0.3 * M_PI / 180);
  fusion.addFix(walk.t[0], walk.truth[0], r, walk.odom[0], walk.path[0]);
  const Pose2D jump{0.0, 0.8, 0.0};  // odometry relocalised itself by 0.8 m
  FixVerdict last = FixVerdict::kFused;
  int doubtful = 0;
  for (std::size_t i = 30; i <= 150; i += 30) {
    last = fusion.addFix(walk.t[i], walk.truth[i], r, jump.compose(walk.odom[i]), walk.path[i]);
    if (last == FixVerdict::kDoubtful) ++doubtful;
    if (last == FixVerdict::kRecovered) break;
  }
  EXPECT_EQ(last, FixVerdict::kRecovered);
  EXPECT_EQ(doubtful, fusion.params().recovery_fixes - 1);
}

// The four candidates of a node seen from 1 m are the right pose and three others turned by 90
// degree steps about the node: the prediction picks the right one by a wide margin.
TEST(OdometryFusion, ChoosesTheRightCandidate) {
  SyntheticWalk walk(5, 8.0, 0.02);
  OdometryFusion fusion;
  const cv::Matx33d r = fixCovariance(0.004, 0.3 * M_PI / 180);
  fusion.addFix(walk.t[0], walk.truth[0], r, walk.odom[0], walk.path[0]);
  for (std::size_t i = 60; i < walk.t.size(); i += 60) {
    const Pose2D truth = walk.truth[i];
    const Pose2D node{truth.x - 1.0 * std::cos(truth.yaw), truth.y - 1.0 * std::sin(truth.yaw), 0.4};
    std::vector<Pose2D> candidates;
    const Pose2D wearer_in_node = node.inverse().compose(truth);
    const int right = static_cast<int>(i / 60) % 4;
    for (int k = 0; k < 4; ++k)
      candidates.push_back(node.compose(Pose2D{0, 0, (k - right) * M_PI / 2}).compose(wearer_in_node));
    const Prediction p = fusion.predict(walk.t[i], walk.odom[i], walk.path[i]);
    const CandidateChoice choice = fusion.choose(candidates, r, p);
    EXPECT_EQ(choice.chosen, right) << "at t = " << walk.t[i];
    EXPECT_TRUE(choice.clear) << "margin " << choice.margin_sigmas;
  }
}

TEST(OdometryFusion, IdentifiesTheNearestNodeOrSaysWhyNot) {
  std::vector<GroundNode> nodes;
  for (int i = 0; i < 5; ++i)
    for (int j = 0; j < 5; ++j) nodes.push_back({100 + 7 * (5 * i + j), 1.2 * i, 1.2 * j, 0.0});
  nodes.push_back({999, 2.4 + 0.15, 2.4, 0.0});  // a node crowding (2.4, 2.4)
  const NodeMap map("map", 0.0, NodeModel(), nodes);
  OdometryFusion fusion;
  Prediction prediction;
  const cv::Vec3d camera(1.0, 1.0, 1.0);
  const auto rayTo = [&](double x, double y) { return cv::normalize(cv::Vec3d(x, y, 0.0) - camera); };

  EXPECT_EQ(fusion.identify(camera, rayTo(1.2, 1.2), map, prediction).reason, "no_prediction");
  fusion.addFix(0.0, {1.0, 1.0, 0.0}, fixCovariance(0.004, 0.005), {0, 0, 0}, 0.0);
  prediction = fusion.predict(1.0, {0.0, 0.0, 0.0}, 0.0);
  const Identification near = fusion.identify(camera, rayTo(1.25, 1.17), map, prediction);
  ASSERT_NE(near.node, nullptr) << near.reason;
  EXPECT_EQ(near.node->id, 100 + 7 * 6);
  EXPECT_NEAR(near.distance_m, std::hypot(0.05, 0.03), 1e-9);
  EXPECT_NEAR(near.floor_point[2], 0.0, 1e-12);
  EXPECT_EQ(fusion.identify(camera, rayTo(1.8, 1.8), map, prediction).reason, "too_far");
  const Identification crowded = fusion.identify(camera, rayTo(2.45, 2.4), map, prediction);
  EXPECT_TRUE(crowded.ambiguous);
  EXPECT_EQ(crowded.node, nullptr);
  EXPECT_EQ(fusion.identify(camera, cv::Vec3d(0, 0, 1), map, prediction).reason, "ray_misses_floor");
  const Prediction old = fusion.predict(fusion.params().max_fix_age_s + 1.0, {0, 0, 0}, 0.0);
  EXPECT_EQ(fusion.identify(camera, rayTo(1.2, 1.2), map, old).reason, "fix_too_old");
}

TEST(OdometryFusion, ParamsValidate) {
  OdometryFusionParams p;
  EXPECT_EQ(p.validate(), "");
  p.gate_mahalanobis = 0.5;
  EXPECT_NE(p.validate().find("gate_mahalanobis = 0.5"), std::string::npos);
}
