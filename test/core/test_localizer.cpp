// Localizer on synthetic walks: a wearer walks over a grid of nodes, the down camera sees the node
// behind them, the vision gives noisy camera-in-node poses (mostly unread, orientation unknown), the
// odometry drifts as ground-node.md says (2 % scale, 0.3 deg/sqrt(s)). The Localizer must name the
// nodes by projection, choose the right candidate, never publish a wrong pose, shrug off a planted
// sticker, recover from a wrong start and keep an honest keep-out zone.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <random>

#include "ground_node_localization/localizer.h"

using namespace ground_node_localization;

namespace {

constexpr double kDeg = M_PI / 180.0;

double wrap(double a) { return std::remainder(a, 2.0 * M_PI); }

Pose poseXyzYaw(double x, double y, double z, double yaw) {
  Pose p = Pose::rotationZ(yaw);
  p.translation = {x, y, z};
  return p;
}

// Camera on the lower back, 0.1 m behind the vest origin, looking backwards 50 degrees below horizontal.
Pose mount() {
  const double c = std::cos(50 * kDeg), s = std::sin(50 * kDeg);
  Pose p;
  p.rotation = cv::Matx33d(0, s, -c,  //
                           1, 0, 0,   //
                           0, -c, -s);
  p.translation = {-0.1, 0.0, 0.0};
  return p;
}

// Nodes every 1.2 m with random headings, or all with heading 0 (`aligned`, where a sticker moved by
// whole pitches looks exactly like another node).
NodeMap gridMap(unsigned seed, bool aligned = false) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> yaw(-M_PI, M_PI);
  std::vector<GroundNode> nodes;
  for (int i = 0; i < 30; ++i)
    for (int j = 0; j < 20; ++j) nodes.push_back({1000 + 20 * i + j, 1.2 * i, 1.2 * j, aligned ? 0.0 : yaw(rng)});
  return NodeMap("map", 0.0, NodeModel(), nodes);
}

struct Frame {
  double t = 0;
  Pose base_in_map, base_in_odom;
  const GroundNode* node = nullptr;  // the node in view (truth)
  Pose camera_in_node;               // truth
};

// A walk over the grid with turns; the odometry drifts by +-2 % scale and a heading random walk.
std::vector<Frame> walk(const NodeMap& map, unsigned seed, double duration_s, double speed_m_s = 1.2) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> n01;
  const double dt = 1.0 / 15.0, q = 0.3 * kDeg;
  const double scale = (seed % 2 ? 1.02 : 0.98);
  double x = 6.0, y = 6.0, yaw = 0.2 + 0.1 * seed, ox = 0.0, oy = 0.0, oyaw = 0.0;
  std::vector<Frame> out;
  const Pose camera_in_base = mount();
  for (double t = 0; t <= duration_s; t += dt) {
    Frame f;
    f.t = t;
    const double bob = 0.02 * std::sin(2 * M_PI * 1.8 * t);
    f.base_in_map = poseXyzYaw(x, y, 1.0 + bob, yaw);
    f.base_in_odom = poseXyzYaw(ox, oy, 1.0 + bob, oyaw);
    const Pose camera = f.base_in_map * camera_in_base;
    const cv::Vec3d axis = camera.rotation * cv::Vec3d(0, 0, 1);
    const double k = -camera.translation[2] / axis[2];
    const cv::Vec3d floor = camera.translation + k * axis;
    const auto nearest = map.kNearest(floor[0], floor[1], 1);
    if (!nearest.empty() && nearest[0].second < 0.35) {
      f.node = nearest[0].first;
      f.camera_in_node = nodeInMap(*f.node, 0.0).inverse() * camera;
    }
    out.push_back(f);
    // Stay inside the grid: turn back towards its middle when near an edge.
    const double turn = 0.5 * std::sin(0.25 * t + seed) +
                        ((x < 4 || x > 30 || y < 4 || y > 19) ? 1.2 * wrap(std::atan2(11.4 - y, 17.4 - x) - yaw) : 0);
    const double step = speed_m_s * dt, dyaw = turn * dt;
    x += step * std::cos(yaw), y += step * std::sin(yaw), yaw = wrap(yaw + dyaw);
    ox += scale * step * std::cos(oyaw), oy += scale * step * std::sin(oyaw);
    oyaw = wrap(oyaw + dyaw + q * std::sqrt(dt) * n01(rng));
  }
  return out;
}

// What the vision pipeline would give: the pose measured with ~1 cm / 0.3 deg of noise, its four
// turns, the orientation known only when `oriented` (else candidate 0 is a random turn).
PoseResult vision(const Frame& f, std::mt19937& rng, bool oriented, long long decoded_id) {
  std::normal_distribution<double> n01;
  PoseResult r;
  r.fix = true;
  Pose measured = f.camera_in_node;
  measured.translation += cv::Vec3d(0.01 * n01(rng), 0.01 * n01(rng), 0.01 * n01(rng));
  measured = Pose::rotationZ(0.3 * kDeg * n01(rng)) * measured;
  const int first = oriented ? 0 : static_cast<int>(rng() % 4);
  for (int k = 0; k < 4; ++k) r.camera_in_node.push_back(Pose::rotationZ((first + k) * M_PI / 2) * measured);
  r.covariance = cv::Matx66d::zeros();
  for (int i = 0; i < 3; ++i) r.covariance(i, i) = 0.01 * 0.01, r.covariance(i + 3, i + 3) = std::pow(0.3 * kDeg, 2);
  r.oriented_by = oriented ? OrientationSource::kCode : OrientationSource::kAmbiguous;
  r.node_id = decoded_id;
  r.identified_by = decoded_id >= 0 ? IdentificationSource::kDecoded : IdentificationSource::kNone;
  return r;
}

struct Score {
  int frames_with_node = 0, poses = 0, wrong = 0, projected = 0, projected_right = 0, chosen = 0, chosen_right = 0;
  double worst_m = 0, nees_sum = 0;
  int nees_n = 0;
};

void score(const Frame& f, const LocalizerResult& r, Score* s) {
  if (r.identified_by == NodeSource::kProjected && r.projection_error_m >= 0) {
    ++s->projected;
    s->projected_right += r.node_id == f.node->id;
  }
  if (!r.candidates.empty() && r.node_id == f.node->id && r.oriented_by == ChoiceSource::kOdometry) {
    ++s->chosen;
    s->chosen_right += std::fabs(wrap(Pose2D::fromPose(r.candidates[0]).yaw - Pose2D::fromPose(f.base_in_map).yaw)) <
                       45 * kDeg;
  }
  if (!r.reason.empty()) return;
  ++s->poses;
  const double dx = r.base_in_map.translation[0] - f.base_in_map.translation[0];
  const double dy = r.base_in_map.translation[1] - f.base_in_map.translation[1];
  const double dyaw = wrap(Pose2D::fromPose(r.base_in_map).yaw - Pose2D::fromPose(f.base_in_map).yaw);
  const double e = std::hypot(dx, dy);
  s->worst_m = std::max(s->worst_m, e);
  if (e > 0.15 || std::fabs(dyaw) > 10 * kDeg) ++s->wrong;
  const cv::Matx22d c(r.covariance(0, 0), r.covariance(0, 1), r.covariance(1, 0), r.covariance(1, 1));
  const cv::Vec2d d(dx, dy);
  s->nees_sum += (d.t() * c.inv() * d)(0) / 2.0;
  ++s->nees_n;
}

}  // namespace

TEST(Odometer, CountsPathNotDisplacement) {
  Odometer odometer;
  odometer.add(0.0, {0, 0, 0});
  odometer.add(1.0, {1, 0, 0});
  odometer.add(2.0, {0, 0, 0});  // back where it started: 2 m travelled
  EXPECT_NEAR(odometer.at(2.0, {0, 0, 0}), 2.0, 1e-9);
  EXPECT_NEAR(odometer.at(2.5, {0.5, 0, 0}), 2.5, 1e-9);
  EXPECT_NEAR(odometer.at(0.5, {0.5, 0, 0}), 0.5, 1e-9);
  odometer.add(1.5, {9, 9, 0});  // older than the latest: ignored
  EXPECT_NEAR(odometer.at(2.0, {0, 0, 0}), 2.0, 1e-9);
}

// The goal figures of issue 6 on synthetic walks: one decoded node at the start, then 5 % of the
// frames decoded; the rest named by projection and oriented by the prediction.
TEST(Localizer, NamesNodesAndChoosesCandidatesByOdometry) {
  const NodeMap map = gridMap(3);
  Score s;
  for (unsigned seed = 1; seed <= 8; ++seed) {
    Localizer localizer(map, LocalizerParams());
    std::mt19937 rng(seed);
    bool started = false;
    for (const Frame& f : walk(map, seed, 60.0)) {
      localizer.observeOdometry(f.t, f.base_in_odom);  // the odometry runs at every frame, 15 Hz
      if (!f.node) continue;
      ++s.frames_with_node;
      const bool decoded = !started || rng() % 20 == 0;
      const PoseResult v = vision(f, rng, decoded, decoded ? f.node->id : -1);
      const LocalizerResult r = localizer.process({f.t, &v, mount(), true, f.base_in_odom});
      started = started || r.reason.empty();
      score(f, r, &s);
    }
  }
  ASSERT_GT(s.frames_with_node, 1000);
  EXPECT_EQ(s.wrong, 0);
  EXPECT_GE(s.projected_right, 0.995 * s.projected) << s.projected_right << " / " << s.projected;
  EXPECT_GE(s.chosen_right, 0.99 * s.chosen) << s.chosen_right << " / " << s.chosen;
  EXPECT_GE(s.poses, 0.95 * s.frames_with_node) << s.poses << " poses, " << s.frames_with_node << " frames";
  EXPECT_LT(s.worst_m, 0.05);
  const double nees = s.nees_sum / s.nees_n;
  EXPECT_GT(nees, 0.3);
  EXPECT_LT(nees, 2.0);
  std::printf("frames %d, poses %d, projected right %d / %d, chosen right %d / %d, worst %.1f mm, NEES/2 %.2f\n",
              s.frames_with_node, s.poses, s.projected_right, s.projected, s.chosen_right, s.chosen, 1000 * s.worst_m,
              nees);
}

// The state the detector predicts from carries the last accepted fix's camera (TrackState::camera_anchor):
// the node it measured, the camera in the map through that node, and the odometry then. A start pose
// has none, nor does an estimate that was dropped (an odometry jump).
TEST(Localizer, TrackStateCarriesTheLastFixsCamera) {
  const NodeMap map = gridMap(3);
  Localizer localizer(map, LocalizerParams());
  std::mt19937 rng(5);
  const std::vector<Frame> frames = walk(map, 5, 20.0);
  localizer.observeOdometry(frames[0].t, frames[0].base_in_odom);
  localizer.setInitialPose(frames[0].t, Pose2D::fromPose(frames[0].base_in_map), cv::Matx33d::diag({1e-4, 1e-4, 1e-4}),
                           frames[0].base_in_odom);
  EXPECT_FALSE(localizer.trackState(frames[0].t).camera_anchor) << "a start pose has no camera";
  int checked = 0;
  for (const Frame& f : frames) {
    localizer.observeOdometry(f.t, f.base_in_odom);
    if (!f.node) continue;
    const PoseResult v = vision(f, rng, true, f.node->id);
    const LocalizerResult r = localizer.process({f.t, &v, mount(), true, f.base_in_odom});
    const TrackState state = localizer.trackState(f.t);
    if (!r.reason.empty()) continue;
    ASSERT_TRUE(state.camera_anchor) << "t " << f.t;
    EXPECT_EQ(state.camera_anchor_node_id, f.node->id);
    EXPECT_DOUBLE_EQ(state.camera_anchor_stamp_s, state.anchor_stamp_s);
    // The fix's own camera (1 cm of noise per axis in the synthetic vision), not the fused pose's.
    const Pose truth = f.base_in_map * mount();
    const Pose expected = nodeInMap(*f.node, 0.0) * v.camera_in_node[0];
    EXPECT_LT(cv::norm(state.camera_anchor_in_map.translation - expected.translation), 1e-9);
    EXPECT_LT(cv::norm(state.camera_anchor_in_map.translation - truth.translation), 0.06);
    EXPECT_LT(cv::norm(state.camera_anchor_base_in_odom.translation - f.base_in_odom.translation), 1e-12);
    for (int i = 0; i < 3; ++i) EXPECT_NEAR(state.camera_anchor_covariance(i, i), 1e-4, 1e-9);
    ++checked;
  }
  EXPECT_GT(checked, 50);
  // An odometry jump drops the estimate, and the camera with it.
  const Frame& last = frames.back();
  Pose jumped = last.base_in_odom;
  jumped.translation[0] += 5.0;
  localizer.observeOdometry(last.t + 0.05, jumped);
  EXPECT_FALSE(localizer.trackState(last.t + 0.05).camera_anchor);
}

// A fix from several nodes (PoseEstimator::estimateJoint) is the camera's pose against its target: where
// the projection names another node, the other nodes' points were placed wrongly and no pose goes out;
// where it names the target, the pose goes out, its covariance holding the survey (not added again).
TEST(Localizer, AJointFixNamedAsAnotherNodeGivesNoPose) {
  const NodeMap map = gridMap(3);
  Localizer localizer(map, LocalizerParams());
  std::mt19937 rng(5);
  int named_other = 0, refused = 0, named_target = 0, published = 0;
  double sigma_joint = 0.0, sigma_single = 0.0;
  bool started = false;
  for (const Frame& f : walk(map, 5, 60.0)) {
    localizer.observeOdometry(f.t, f.base_in_odom);
    if (!f.node) continue;
    PoseResult v = vision(f, rng, !started, !started ? f.node->id : -1);
    if (!started) {
      started = localizer.process({f.t, &v, mount(), true, f.base_in_odom}).reason.empty();
      continue;
    }
    Localizer single = localizer;  // the same state, the fix as one node's
    const LocalizerResult one = single.process({f.t, &v, mount(), true, f.base_in_odom});
    const bool other = (named_other + named_target) % 2 == 0;
    v.joint_target_id = other ? f.node->id + 1 : f.node->id;
    v.joint_node_ids = {f.node->id + 7};
    v.survey_in_covariance = true;
    const LocalizerResult r = localizer.process({f.t, &v, mount(), true, f.base_in_odom});
    if (other) {
      ++named_other;
      refused += r.reason == "joint_fix_names_another_node";
    } else if (one.reason.empty()) {
      ++named_target;
      published += r.reason.empty();
      if (r.reason.empty()) {
        sigma_joint += std::sqrt(r.covariance(0, 0));
        sigma_single += std::sqrt(one.covariance(0, 0));
      }
    }
  }
  ASSERT_GT(named_other, 40);
  EXPECT_EQ(refused, named_other);
  EXPECT_EQ(published, named_target);
  // Without the survey added again the covariance is smaller than the same fix's as one node's.
  EXPECT_LT(sigma_joint, sigma_single);
}

// A sticker that carries another node's valid id (5 m or more away) is read on several frames: the
// pose follows the projection, the decoded id counts as a disagreement, and nothing jumps.
TEST(Localizer, PlantedMisreadDoesNotMovePose) {
  const NodeMap map = gridMap(4);
  Localizer localizer(map, LocalizerParams());
  std::mt19937 rng(11);
  Score s;
  int planted_frames = 0, disagreements = 0;
  long long planted_node = -1;
  bool started = false;
  for (const Frame& f : walk(map, 2, 40.0)) {
    localizer.observeOdometry(f.t, f.base_in_odom);
    if (!f.node) continue;
    // Every node seen from 10 s to 14 s carries a wrong id.
    if (f.t > 10 && f.t < 14 && planted_node != f.node->id) planted_node = f.node->id;
    const bool planted = f.node->id == planted_node;
    long long shown = -1;
    if (!started) shown = f.node->id;
    if (planted) shown = f.node->id + 20 * 6 + 3;  // 7.2 m and 3.6 m away in the grid
    const PoseResult v = vision(f, rng, shown >= 0, shown);
    const LocalizerResult r = localizer.process({f.t, &v, mount(), true, f.base_in_odom});
    started = started || (r.reason.empty() && r.trusted);  // decoded nodes until the start is confirmed
    planted_frames += planted;
    disagreements += r.disagreement;
    if (planted && r.reason.empty()) {
      EXPECT_EQ(r.node_id, f.node->id);
    }
    score(f, r, &s);
  }
  ASSERT_GT(planted_frames, 10);
  EXPECT_EQ(disagreements, planted_frames);
  EXPECT_EQ(s.wrong, 0);
  EXPECT_LT(s.worst_m, 0.05);
}

// The same, with `refuse`: the planted frames give no pose at all.
TEST(Localizer, RefusePolicyGivesNoPoseOnDisagreement) {
  const NodeMap map = gridMap(4);
  LocalizerParams params;
  params.disagreement_policy = DisagreementPolicy::kRefuse;
  Localizer localizer(map, params);
  std::mt19937 rng(12);
  int refused = 0;
  bool started = false;
  for (const Frame& f : walk(map, 2, 20.0)) {
    localizer.observeOdometry(f.t, f.base_in_odom);
    if (!f.node) continue;
    const bool planted = started && f.t > 8 && f.t < 10;
    const long long shown = !started ? f.node->id : planted ? f.node->id + 20 * 6 + 3 : -1;
    const PoseResult v = vision(f, rng, shown >= 0, shown);
    const LocalizerResult r = localizer.process({f.t, &v, mount(), true, f.base_in_odom});
    started = started || (r.reason.empty() && r.trusted);
    if (planted) {
      EXPECT_EQ(r.reason, "decoded_disagrees_with_odometry");
      ++refused;
    }
  }
  EXPECT_GT(refused, 0);
}

// The walk starts on a planted sticker (nothing to contradict it yet): that start stays unconfirmed,
// so no keep-out and no map -> odom; the first real decoded node contradicts it and starts again, and
// a second real node confirms. Its poses go out untrusted (publish_unconfirmed_start, the default; a
// planted start's are wrong, which is why nothing else trusts them), or not at all (false). No trusted
// pose is ever wrong.
TEST(Localizer, PlantedStickerAtStartNeverGivesATrustedPose) {
  const NodeMap map = gridMap(5);
  for (const bool publish_unconfirmed : {true, false}) {
    SCOPED_TRACE(publish_unconfirmed ? "publish_unconfirmed_start" : "no pose until confirmed");
    LocalizerParams params;
    params.publish_unconfirmed_start = publish_unconfirmed;
    Localizer localizer(map, params);
    std::mt19937 rng(13);
    double confirmed_at = -1;
    int wrong = 0, poses = 0, planted_frames = 0, unconfirmed_poses = 0, unconfirmed_wrong = 0;
    int unconfirmed_states = 0;
    long long first_node = -1;
    for (const Frame& f : walk(map, 3, 40.0)) {
      localizer.observeOdometry(f.t, f.base_in_odom);
      if (!f.node) continue;
      if (first_node < 0) first_node = f.node->id;
      long long shown = -1;
      if (f.node->id == first_node && f.t < 3) shown = f.node->id + 20 * 6 + 3, ++planted_frames;  // 7.2, 3.6 m off
      else if (f.t > 5 && rng() % 4 == 0) shown = f.node->id;
      const PoseResult v = vision(f, rng, shown >= 0, shown);
      const LocalizerResult r = localizer.process({f.t, &v, mount(), true, f.base_in_odom});
      if (r.confirmed && confirmed_at < 0) confirmed_at = f.t;
      // The tracking state says when the estimate is a published start nothing confirmed (CodeReader
      // then matches codes on tracked frames too).
      const bool start_unconfirmed = localizer.trackState(f.t).start_unconfirmed;
      if (confirmed_at >= 0) EXPECT_FALSE(start_unconfirmed) << "at " << f.t;
      if (!publish_unconfirmed) EXPECT_FALSE(start_unconfirmed) << "at " << f.t;
      unconfirmed_states += start_unconfirmed;
      Score s;
      score(f, r, &s);
      if (confirmed_at < 0) {
        if (publish_unconfirmed) {
          EXPECT_TRUE(!r.reason.empty() || !r.trusted) << "a trusted pose before the start was confirmed, at " << f.t;
        } else {
          EXPECT_NE(r.reason, "") << "a pose before the start was confirmed, at " << f.t;
        }
        EXPECT_FALSE(localizer.keepOut(f.t, true, f.t, f.base_in_odom).valid);
        Pose ignored;
        EXPECT_FALSE(localizer.mapToOdom(&ignored));
        unconfirmed_poses += s.poses;
        unconfirmed_wrong += s.wrong;
        continue;
      }
      EXPECT_TRUE(r.trusted) << "at " << f.t;
      wrong += s.wrong;
      poses += s.poses;
    }
    ASSERT_GT(planted_frames, 3);
    ASSERT_GE(confirmed_at, 5.0) << "never confirmed, or confirmed by the planted sticker";
    EXPECT_LT(confirmed_at, 15.0);
    EXPECT_EQ(wrong, 0);
    EXPECT_GT(poses, 100);
    if (publish_unconfirmed) {
      EXPECT_GT(unconfirmed_states, 3);
      EXPECT_GT(unconfirmed_wrong, 0);  // the planted start's: the reason none of them is trusted
      EXPECT_GT(unconfirmed_poses, unconfirmed_wrong);  // the real node's restart, published before it is confirmed
    } else {
      EXPECT_EQ(unconfirmed_poses, 0);
    }
    std::printf("%s: confirmed at %.1f s, %d poses after it, none wrong; %d untrusted before it (%d wrong)\n",
                publish_unconfirmed ? "publish_unconfirmed_start" : "no pose until confirmed", confirmed_at, poses,
                unconfirmed_poses, unconfirmed_wrong);
  }
}

// Two planted stickers at a consistent offset, seen one after the other mid-walk, agree with each
// other: the estimate relocates to their explanation, but unconfirmed (no pose, empty zone, no
// map -> odom); the next real decoded node agrees with the estimate before and undoes it.
TEST(Localizer, TwoPlantedStickersAtAConsistentOffsetAreUndone) {
  const NodeMap map = gridMap(11, true);
  Localizer localizer(map, LocalizerParams());
  std::mt19937 rng(19);
  std::vector<long long> planted;
  int wrong = 0, relocations = 0, undone = 0, valid_zones_while_relocated = 0;
  bool relocated = false;
  long long previous_node = -1;
  for (const Frame& f : walk(map, 9, 50.0)) {
    localizer.observeOdometry(f.t, f.base_in_odom);
    if (!f.node) continue;
    // From 15 s on the first two new nodes carry the ids of the nodes 3 pitches away (consistent).
    if (f.t > 15 && planted.size() < 2 && f.node->id != previous_node) planted.push_back(f.node->id);
    previous_node = f.node->id;
    const bool is_planted = std::find(planted.begin(), planted.end(), f.node->id) != planted.end();
    long long shown = f.t < 8 ? f.node->id : -1;  // real nodes read: they start and confirm the estimate
    if (is_planted) shown = f.node->id + 3 * 20;
    else if (f.t > 15 && !planted.empty() && rng() % 6 == 0) shown = f.node->id;
    const PoseResult v = vision(f, rng, shown >= 0, shown);
    const LocalizerResult r = localizer.process({f.t, &v, mount(), true, f.base_in_odom});
    relocations += r.relocated;
    undone += r.relocation_undone;
    if (getenv("DEBUG_LOCALIZER") && shown >= 0)
      std::printf("t %.2f node %lld shown %lld -> '%s' id %lld by %d dis %d verdict %s trust '%s'\n", f.t, f.node->id,
                  shown, r.reason.c_str(), r.node_id, int(r.identified_by), int(r.disagreement), verdictName(r.verdict),
                  localizer.untrustedReason().c_str());
    if (r.relocated) relocated = true;
    if (r.relocation_undone) relocated = false;
    if (relocated) {
      EXPECT_NE(r.reason, "");
      valid_zones_while_relocated += localizer.keepOut(f.t, true, f.t, f.base_in_odom).valid;
    }
    Score s;
    score(f, r, &s);
    wrong += s.wrong;
  }
  ASSERT_EQ(planted.size(), 2u);
  ASSERT_GE(relocations, 1);
  EXPECT_EQ(undone, relocations);
  EXPECT_EQ(valid_zones_while_relocated, 0);
  EXPECT_EQ(wrong, 0);
  EXPECT_EQ(localizer.untrustedReason(), "");
}

// keep_out: radius + 3 sigma around the predicted position, sigma growing with the drift; empty
// once sigma exceeds max_position_sigma or the fix is older than max_fix_age.
TEST(Localizer, KeepOutGrowsThenEmpties) {
  const NodeMap map = gridMap(6);
  LocalizerParams params;
  params.fusion.max_position_sigma_m = 0.3;
  params.fusion.max_fix_age_s = 60.0;
  Localizer localizer(map, params);
  std::mt19937 rng(14);
  const std::vector<Frame> frames = walk(map, 4, 120.0);
  EXPECT_EQ(localizer.keepOut(0.0, true, 0.0, frames[0].base_in_odom).reason, "no_absolute_pose");
  double fix_t = -1;
  for (const Frame& f : frames) {
    localizer.observeOdometry(f.t, f.base_in_odom);
    if (!f.node) continue;
    const PoseResult v = vision(f, rng, true, f.node->id);
    const LocalizerResult r = localizer.process({f.t, &v, mount(), true, f.base_in_odom});
    if (r.reason.empty() && r.trusted) {
      fix_t = f.t;
      break;
    }
  }
  ASSERT_GE(fix_t, 0.0);
  double first_sigma = -1, previous_sigma = 0;
  bool emptied = false;
  for (const Frame& f : frames) {
    if (f.t <= fix_t) continue;
    localizer.observeOdometry(f.t, f.base_in_odom);
    const KeepOutCircle k = localizer.keepOut(f.t, true, f.t, f.base_in_odom);
    if (!k.valid) {
      EXPECT_EQ(k.reason, "too_uncertain");
      EXPECT_GT(k.sigma_m, 0.3);
      EXPECT_TRUE(k.polygon.empty());
      emptied = true;
      break;
    }
    if (first_sigma < 0) first_sigma = k.sigma_m;
    EXPECT_NEAR(k.radius_m, 0.6 + 3 * k.sigma_m, 1e-9);
    ASSERT_EQ(k.polygon.size(), 24u);
    // The truth lies inside the zone (the zone is 3 sigma plus the radius wide).
    EXPECT_LT(std::hypot(k.centre_x - f.base_in_map.translation[0], k.centre_y - f.base_in_map.translation[1]),
              k.radius_m);
    previous_sigma = k.sigma_m;
  }
  EXPECT_TRUE(emptied);
  EXPECT_GT(previous_sigma, 10 * first_sigma);  // it grew with the drift (not monotonically: the heading's
                                                // lever arm shrinks when the wearer turns back)
  // Age alone empties it too.
  LocalizerParams young = params;
  young.fusion.max_fix_age_s = 1.0;
  localizer.setParams(young);
  EXPECT_EQ(localizer.keepOut(fix_t + 2.0, true, fix_t + 2.0, frames[0].base_in_odom).reason, "fix_too_old");
}

// Without odometry: decoded, oriented nodes give poses once a second decoded node confirmed the first
// (within the speed bound); unread or unoriented ones none; the keep-out sigma grows at the speed bound.
TEST(Localizer, WorksWithoutOdometry) {
  const NodeMap map = gridMap(7);
  Localizer localizer(map, LocalizerParams());
  std::mt19937 rng(15);
  int poses = 0, refused = 0;
  double last_fix = -1;
  bool confirmed = false;
  for (const Frame& f : walk(map, 5, 40.0)) {
    if (!f.node) continue;
    const bool decoded = rng() % 3 == 0;
    const bool oriented = rng() % 2 == 0;
    const PoseResult v = vision(f, rng, oriented, decoded ? f.node->id : -1);
    const LocalizerResult r = localizer.process({f.t, &v, mount(), false, Pose()});
    confirmed = confirmed || r.confirmed;
    if (decoded && oriented && !confirmed) {
      EXPECT_EQ(r.reason, "");  // the start's pose is published (publish_unconfirmed_start), untrusted
      EXPECT_FALSE(r.trusted);
      EXPECT_FALSE(localizer.keepOut(f.t, false, 0.0, Pose()).valid);
      ++refused;
    } else if (decoded && oriented) {
      ASSERT_EQ(r.reason, "") << "at " << f.t;
      Score s;
      score(f, r, &s);
      EXPECT_EQ(s.wrong, 0);
      ++poses;
      last_fix = f.t;
    } else {
      EXPECT_NE(r.reason, "");
      ++refused;
    }
  }
  EXPECT_GT(poses, 10);
  EXPECT_GT(refused, 10);
  EXPECT_TRUE(confirmed);
  const KeepOutCircle at_fix = localizer.keepOut(last_fix, false, 0.0, Pose());
  const KeepOutCircle k = localizer.keepOut(last_fix + 0.1, false, 0.0, Pose());
  ASSERT_TRUE(k.valid);
  EXPECT_GT(at_fix.sigma_m, 0.005);
  EXPECT_NEAR(k.sigma_m - at_fix.sigma_m, 2.0 * 0.1, 1e-9);  // the default speed bound, 2 m/s
  EXPECT_EQ(localizer.keepOut(last_fix + 1.0, false, 0.0, Pose()).reason, "too_uncertain");
}

// A start node (and heading) names the first unread node and chooses its candidate.
TEST(Localizer, StartNodeAndHeading) {
  const NodeMap map = gridMap(8);
  const std::vector<Frame> frames = walk(map, 6, 10.0);
  std::size_t first = 0;
  while (!frames[first].node) ++first;
  const Frame& f = frames[first];
  LocalizerParams params;
  params.start_node_id = f.node->id;
  std::mt19937 rng(16);
  const PoseResult v = vision(f, rng, false, -1);
  {
    Localizer localizer(map, params);
    const LocalizerResult r = localizer.process({f.t, &v, mount(), true, f.base_in_odom});
    EXPECT_EQ(r.reason, "orientation_ambiguous");
    EXPECT_EQ(r.node_id, f.node->id);
    EXPECT_EQ(r.candidates.size(), 4u);
  }
  params.start_yaw_known = true;
  params.start_yaw_rad = Pose2D::fromPose(f.base_in_map).yaw + 20 * kDeg;  // a rough heading is enough
  Localizer localizer(map, params);
  const LocalizerResult r = localizer.process({f.t, &v, mount(), true, f.base_in_odom});
  ASSERT_EQ(r.reason, "");
  Score s;
  score(f, r, &s);
  EXPECT_EQ(s.wrong, 0);
  EXPECT_EQ(r.projection_error_m, -1.0);
}

// An initial pose (rviz "2D Pose Estimate") lets the first unread node be named by projection.
TEST(Localizer, InitialPoseStartsProjection) {
  const NodeMap map = gridMap(9);
  const std::vector<Frame> frames = walk(map, 7, 10.0);
  Localizer localizer(map, LocalizerParams());
  const Pose2D start = Pose2D::fromPose(frames[0].base_in_map);
  localizer.setInitialPose(0.0, {start.x + 0.03, start.y - 0.02, start.yaw + 2 * kDeg},
                           cv::Matx33d(0.05 * 0.05, 0, 0, 0, 0.05 * 0.05, 0, 0, 0, std::pow(3 * kDeg, 2)),
                           frames[0].base_in_odom);
  std::mt19937 rng(17);
  int named = 0;
  for (const Frame& f : frames) {
    localizer.observeOdometry(f.t, f.base_in_odom);
    if (!f.node) continue;
    const PoseResult v = vision(f, rng, false, -1);
    const LocalizerResult r = localizer.process({f.t, &v, mount(), true, f.base_in_odom});
    if (r.reason.empty()) {
      EXPECT_EQ(r.node_id, f.node->id);
      EXPECT_EQ(r.identified_by, NodeSource::kProjected);
      ++named;
    }
  }
  EXPECT_GT(named, 20);
}

// With the inflate policy a prediction too vague to choose still gives a pose, with a covariance
// that spans the alternatives; with hold_back it gives none.
TEST(Localizer, LowMarginPolicies) {
  const NodeMap map = gridMap(10);
  const std::vector<Frame> frames = walk(map, 8, 10.0);
  std::size_t i = 0;
  while (!frames[i].node) ++i;
  const Frame& f = frames[i];
  const Pose2D truth = Pose2D::fromPose(f.base_in_map);
  // A vague prior (0.6 m, 60 degrees): the candidates, 1.3 m apart, are not clearly told apart. The
  // node is decoded (the projection is too uncertain to name it), its orientation not.
  const cv::Matx33d vague(0.6 * 0.6, 0, 0, 0, 0.6 * 0.6, 0, 0, 0, std::pow(60 * kDeg, 2));
  std::mt19937 rng(18);
  const PoseResult v = vision(f, rng, false, f.node->id);
  LocalizerParams params;
  {
    Localizer localizer(map, params);
    localizer.setInitialPose(f.t, truth, vague, f.base_in_odom);
    EXPECT_EQ(localizer.process({f.t, &v, mount(), true, f.base_in_odom}).reason, "candidate_margin_low");
  }
  params.low_margin_policy = LowMarginPolicy::kInflate;
  Localizer localizer(map, params);
  localizer.setInitialPose(f.t, truth, vague, f.base_in_odom);
  const LocalizerResult r = localizer.process({f.t, &v, mount(), true, f.base_in_odom});
  ASSERT_EQ(r.reason, "");
  EXPECT_EQ(r.oriented_by, ChoiceSource::kOdometry);
  EXPECT_GT(r.covariance(5, 5), std::pow(5 * kDeg, 2));
}

// Runs a walk with the start confirmed (decoded nodes for the first 4 s, then one frame in 8) and an
// odometry fault from `fault_t`: `odometry(f)` gives what the odometry reads, or false while it is
// silent. Checks the keep-out contract on every frame: a valid zone holds the truth and follows
// radius + 3 sigma, and reports the first frame's reasons.
struct FaultRun {
  std::vector<std::string> reasons;  // keep-out reason per frame ("" valid)
  std::vector<double> t;
  int contained = 0, valid = 0, wrong = 0;
  double first_valid_after_fault = -1;
};

template <class OdometryFn>
FaultRun runWithOdometryFault(unsigned seed, double fault_t, OdometryFn odometry) {
  const NodeMap map = gridMap(seed);
  Localizer localizer(map, LocalizerParams());
  std::mt19937 rng(seed);
  FaultRun run;
  double last_odometry_t = -1;
  Pose last_odometry;
  for (const Frame& f : walk(map, seed, 40.0)) {
    Pose odom;
    const bool have = odometry(f, &odom);
    if (have) {
      localizer.observeOdometry(f.t, odom);
      last_odometry_t = f.t, last_odometry = odom;
    }
    if (f.node) {
      const bool decoded = f.t < 4 || rng() % 8 == 0;
      const PoseResult v = vision(f, rng, decoded, decoded ? f.node->id : -1);
      const LocalizerResult r = localizer.process({f.t, &v, mount(), have, odom});
      Score s;
      score(f, r, &s);
      run.wrong += s.wrong;
    }
    const KeepOutCircle k = localizer.keepOut(f.t, last_odometry_t >= 0, last_odometry_t, last_odometry);
    run.t.push_back(f.t);
    run.reasons.push_back(k.valid ? "" : k.reason);
    if (k.valid) {
      ++run.valid;
      const double off = std::hypot(k.centre_x - f.base_in_map.translation[0], k.centre_y - f.base_in_map.translation[1]);
      run.contained += off < k.radius_m;
      if (getenv("DEBUG_LOCALIZER") && off >= k.radius_m)
        std::printf("t %.2f off %.2f radius %.2f sigma %.3f\n", f.t, off, k.radius_m, k.sigma_m);
      EXPECT_NEAR(k.radius_m, 0.6 + 3 * k.sigma_m, 1e-9);
      if (f.t > fault_t && run.first_valid_after_fault < 0) run.first_valid_after_fault = f.t;
    }
  }
  return run;
}

// The odometry steps 5 m at 20 s (a relocalising VO): a reset. The zone is empty from that frame
// on, naming the jump, until decoded nodes restart and confirm the estimate; it never sits 5 m off.
TEST(Localizer, OdometryJumpEmptiesKeepOutUntilTrustedFixes) {
  const FaultRun run = runWithOdometryFault(12, 20.0, [](const Frame& f, Pose* odom) {
    *odom = f.base_in_odom;
    if (f.t >= 20.0) odom->translation[0] += 5.0;
    return true;
  });
  EXPECT_EQ(run.wrong, 0);
  EXPECT_EQ(run.contained, run.valid);
  std::size_t i = 0;
  while (run.t[i] < 20.0) ++i;
  EXPECT_EQ(run.reasons[i], "odometry_jump");
  EXPECT_GT(run.first_valid_after_fault, 20.0) << "never trusted again";
  EXPECT_LT(run.first_valid_after_fault, 35.0);
  std::printf("trusted again %.1f s after the jump\n", run.first_valid_after_fault - 20.0);
}

// The odometry is silent from 15 s to 25 s, then resumes: empty past odometry_timeout
// ("odometry_silent"), still empty when it resumes (what it missed is unknown), until a decoded fix
// restarts the estimate.
TEST(Localizer, OdometrySilenceEmptiesKeepOutUntilTrustedFixes) {
  const FaultRun run = runWithOdometryFault(13, 15.0, [](const Frame& f, Pose* odom) {
    *odom = f.base_in_odom;
    return f.t < 15.0 || f.t >= 25.0;
  });
  EXPECT_EQ(run.wrong, 0);
  EXPECT_EQ(run.contained, run.valid);
  // Inside the silence a zone is valid only where a decoded fix (made without odometry) bounds the
  // wearer, for as long as its bound grown at speed_bound stays under max_position_sigma.
  int silent = 0, bounded_by_a_fix = 0;
  for (std::size_t i = 0; i < run.t.size(); ++i) {
    if (run.t[i] > 15.0 + 0.2 + 0.07 && run.t[i] < 25.0) {
      if (run.reasons[i].empty()) {
        ++bounded_by_a_fix;
      } else {
        EXPECT_EQ(run.reasons[i], "odometry_silent") << run.t[i];
      }
      silent += run.reasons[i] == "odometry_silent";
    }
    if (run.t[i] >= 25.0 && run.t[i] < 25.1) {
      EXPECT_NE(run.reasons[i], "") << "valid at the resume";
    }
  }
  EXPECT_GT(silent, 100);
  EXPECT_LT(bounded_by_a_fix, 30);  // a fix bounds the wearer for 0.25 s at most (0.5 m at 2 m/s)
}

// A fix stamped inside a silence of the odometry stream, processed once the stream has resumed (its wait
// ended by the sample after the silence), can only have odometry that tf interpolated across the silence:
// it counts as a frame without odometry and restarts nothing. A fix after the silence restarts the
// estimate, at the right place.
TEST(Localizer, AFixInsideAnOdometrySilenceIsNotPairedWithInterpolatedOdometry) {
  const NodeMap map = gridMap(16);
  const std::vector<Frame> frames = walk(map, 12, 30.0);
  Localizer localizer(map, LocalizerParams());
  std::mt19937 rng(24);
  const Frame* before = nullptr;  // the last odometry sample before the silence (10 - 20 s)
  for (const Frame& f : frames) {
    if (f.t >= 10.0) break;
    localizer.observeOdometry(f.t, f.base_in_odom);
    before = &f;
    if (!f.node) continue;
    const PoseResult v = vision(f, rng, true, f.node->id);
    localizer.process({f.t, &v, mount(), true, f.base_in_odom});
  }
  ASSERT_TRUE(localizer.trusted());
  std::size_t resume = 0;
  while (frames[resume].t < 20.0) ++resume;
  const Frame* inside = nullptr;  // a node in view in the silence's last 0.5 s
  for (std::size_t i = resume; i-- > 0 && frames[i].t > 19.5;)
    if (frames[i].node) inside = &frames[i];
  ASSERT_NE(inside, nullptr);
  localizer.observeOdometry(frames[resume].t, frames[resume].base_in_odom);  // the stream resumes
  EXPECT_FALSE(localizer.initialised());                                     // odometry_silent
  // What tf would give at the frame's stamp: the two samples around the silence, interpolated.
  const double w = (inside->t - before->t) / (frames[resume].t - before->t);
  Pose interpolated = frames[resume].base_in_odom;
  interpolated.translation = (1 - w) * before->base_in_odom.translation + w * frames[resume].base_in_odom.translation;
  const double interpolation_error_m = cv::norm(interpolated.translation - inside->base_in_odom.translation);
  ASSERT_GT(interpolation_error_m, 0.03);  // the walk did not go straight at a constant speed
  const PoseResult v = vision(*inside, rng, true, inside->node->id);
  const LocalizerResult r = localizer.process({inside->t, &v, mount(), true, interpolated});
  EXPECT_FALSE(r.fused);
  EXPECT_EQ(r.identification_detail, "odometry_silent");
  EXPECT_FALSE(localizer.initialised()) << "anchored on odometry interpolated across the silence";
  // After the silence, decoded fixes restart the estimate where the wearer is.
  double worst_m = 0.0;
  int fused = 0;
  for (std::size_t i = resume; i < frames.size(); ++i) {
    const Frame& f = frames[i];
    localizer.observeOdometry(f.t, f.base_in_odom);
    if (!f.node) continue;
    const PoseResult fix = vision(f, rng, true, f.node->id);
    const LocalizerResult after = localizer.process({f.t, &fix, mount(), true, f.base_in_odom});
    if (!after.fused || !after.reason.empty()) continue;
    ++fused;
    worst_m = std::max(worst_m, std::hypot(after.base_in_map.translation[0] - f.base_in_map.translation[0],
                                           after.base_in_map.translation[1] - f.base_in_map.translation[1]));
  }
  EXPECT_GT(fused, 20);
  EXPECT_LT(worst_m, 0.05);
  std::printf("interpolated odometry %.0f cm off; after the silence %d fixes, worst %.1f cm\n",
              100 * interpolation_error_m, fused, 100 * worst_m);
}

// The zone's sigma is the estimate's actual error covariance (what the pose carries), not the Kalman
// filter's own: standing on one node, the filter's sigma shrinks with every fix although the node's
// survey and the mount's calibration recur on each. The zone at a fix's stamp claims no more than
// the pose published at it, and never less than the recurring part (the mount alone: 4 mm per axis).
TEST(Localizer, KeepOutSigmaIsThePublishedPosesNotTheFiltersOwn) {
  const NodeMap map = gridMap(17);
  const std::vector<Frame> frames = walk(map, 13, 4.0);
  std::size_t i = 0;
  while (!frames[i].node) ++i;
  const Frame& f = frames[i];
  LocalizerParams params;
  Localizer localizer(map, params);
  std::mt19937 rng(25);
  const cv::Matx33d start_covariance(0.05 * 0.05, 0, 0, 0, 0.05 * 0.05, 0, 0, 0, std::pow(3 * kDeg, 2));
  localizer.setInitialPose(f.t, Pose2D::fromPose(f.base_in_map), start_covariance, f.base_in_odom);
  double filter_sigma_m = 0.0, zone_sigma_m = 0.0;
  for (int k = 1; k <= 60; ++k) {  // 4 s standing on the node at 15 Hz
    const double t = f.t + k / 15.0;
    localizer.observeOdometry(t, f.base_in_odom);
    const PoseResult v = vision(f, rng, true, f.node->id);
    const LocalizerResult r = localizer.process({t, &v, mount(), true, f.base_in_odom});
    ASSERT_EQ(r.reason, "") << k;
    const KeepOutCircle zone = localizer.keepOut(t, true, t, f.base_in_odom);
    ASSERT_TRUE(zone.valid);
    const double pose_sigma_m = largestPositionSigma(r.covariance(0, 0), r.covariance(0, 1), r.covariance(1, 1));
    EXPECT_NEAR(zone.sigma_m, pose_sigma_m, 1e-9) << k;
    EXPECT_GE(zone.sigma_m, params.mount.position_sigma_m) << k;
    filter_sigma_m = localizer.predict(t, f.base_in_odom).position_sigma_m();
    zone_sigma_m = zone.sigma_m;
  }
  // The filter's own, for the record: what the zone used to carry.
  EXPECT_LT(filter_sigma_m, 0.5 * zone_sigma_m);
  std::printf("after 60 fixes of one node: zone sigma %.1f mm, the filter's own %.1f mm\n", 1e3 * zone_sigma_m,
              1e3 * filter_sigma_m);
}

// Sigma grows at speed_bound from the odometry's stamp to the zone's: stale odometry widens the zone.
TEST(Localizer, KeepOutSigmaCountsTheOdometryAge) {
  const NodeMap map = gridMap(14);
  Localizer localizer(map, LocalizerParams());
  std::mt19937 rng(20);
  const std::vector<Frame> frames = walk(map, 10, 20.0);
  const Frame* last = nullptr;
  for (const Frame& f : frames) {
    localizer.observeOdometry(f.t, f.base_in_odom);
    if (!f.node) continue;
    const PoseResult v = vision(f, rng, true, f.node->id);
    localizer.process({f.t, &v, mount(), true, f.base_in_odom});
    last = &f;
    if (localizer.trusted() && f.t > 5) break;
  }
  ASSERT_TRUE(localizer.trusted());
  const KeepOutCircle fresh = localizer.keepOut(last->t, true, last->t, last->base_in_odom);
  const KeepOutCircle aged = localizer.keepOut(last->t + 0.15, true, last->t, last->base_in_odom);
  ASSERT_TRUE(fresh.valid && aged.valid);
  EXPECT_NEAR(aged.sigma_m - fresh.sigma_m, 2.0 * 0.15, 1e-9);
  // Odometry newer than the zone's stamp (the tf timer read the clock before the transform arrived):
  // the wearer may be that far back along the walk, so the sigma grows just the same.
  const KeepOutCircle ahead = localizer.keepOut(last->t - 0.1, true, last->t, last->base_in_odom);
  ASSERT_TRUE(ahead.valid);
  EXPECT_NEAR(ahead.sigma_m - fresh.sigma_m, 2.0 * 0.1, 1e-9);
  EXPECT_EQ(localizer.keepOut(last->t + 0.25, true, last->t, last->base_in_odom).reason, "odometry_silent");
}

// One decoded node alone never makes the zone valid (nor map -> odom): its poses go out untrusted
// (publish_unconfirmed_start), or not at all; initialpose makes the zone valid at once.
TEST(Localizer, StartIsConfirmedBeforeTheZoneIsValid) {
  const NodeMap map = gridMap(15);
  const std::vector<Frame> frames = walk(map, 11, 5.0);
  std::size_t i = 0;
  while (!frames[i].node) ++i;
  const Frame& f = frames[i];
  for (const bool publish_unconfirmed : {true, false}) {
    SCOPED_TRACE(publish_unconfirmed ? "publish_unconfirmed_start" : "no pose until confirmed");
    std::mt19937 rng(22);
    LocalizerParams params;
    params.publish_unconfirmed_start = publish_unconfirmed;
    Localizer localizer(map, params);
    for (int k = 0; k < 10; ++k) {  // the same node, read again and again (standing on it)
      localizer.observeOdometry(f.t + 0.05 * k, f.base_in_odom);
      const PoseResult v = vision(f, rng, true, f.node->id);
      const LocalizerResult r = localizer.process({f.t + 0.05 * k, &v, mount(), true, f.base_in_odom});
      if (publish_unconfirmed) {
        EXPECT_EQ(r.reason, "");
        EXPECT_FALSE(r.trusted);
        EXPECT_LT(std::hypot(r.base_in_map.translation[0] - f.base_in_map.translation[0],
                             r.base_in_map.translation[1] - f.base_in_map.translation[1]), 0.03);
      } else {
        EXPECT_EQ(r.reason, "start_unconfirmed");
      }
      EXPECT_EQ(localizer.keepOut(f.t + 0.05 * k, true, f.t + 0.05 * k, f.base_in_odom).reason, "start_unconfirmed");
      Pose ignored;
      EXPECT_FALSE(localizer.mapToOdom(&ignored));
      // Tracked while its poses are published; not otherwise.
      const TrackState state = localizer.trackState(f.t + 0.05 * k);
      EXPECT_EQ(state.trusted, publish_unconfirmed) << state.reason;
    }
    localizer.setInitialPose(f.t + 0.5, Pose2D::fromPose(f.base_in_map),
                             cv::Matx33d(0.05 * 0.05, 0, 0, 0, 0.05 * 0.05, 0, 0, 0, std::pow(3 * kDeg, 2)),
                             f.base_in_odom);
    EXPECT_TRUE(localizer.keepOut(f.t + 0.5, true, f.t + 0.5, f.base_in_odom).valid);
  }
}

// The mount term of the covariance matches Monte Carlo: random mount errors of the stated size
// move the wearer's pose with the spread addMountUncertainty predicts.
TEST(WearerPose, MountUncertaintyMatchesMonteCarlo) {
  const Pose camera_in_base = mount();
  const Pose camera_in_map = poseXyzYaw(3.0, 2.0, 0.0, 0.7) * Pose::rotationZ(0.0) * [] {
    Pose tilted = mount();
    tilted.translation = {0.0, 0.0, 1.0};
    return tilted;
  }();
  MountUncertainty m;
  m.position_sigma_m = 0.005;
  m.rotation_sigma_rad = 0.5 * kDeg;
  cv::Matx66d analytic = cv::Matx66d::zeros();
  addMountUncertainty(camera_in_map, camera_in_base, m, &analytic);
  std::mt19937 rng(21);
  std::normal_distribution<double> n01;
  const Pose nominal = camera_in_map * camera_in_base.inverse();
  const int n = 20000;
  cv::Matx<double, 3, 3> sample = cv::Matx33d::zeros();  // x, y, yaw
  for (int i = 0; i < n; ++i) {
    const cv::Vec3d dt(m.position_sigma_m * n01(rng), m.position_sigma_m * n01(rng), m.position_sigma_m * n01(rng));
    const cv::Vec3d dr(m.rotation_sigma_rad * n01(rng), m.rotation_sigma_rad * n01(rng),
                       m.rotation_sigma_rad * n01(rng));
    const Pose delta = Pose::fromRvecTvec(dr, dt);
    const Pose perturbed = camera_in_map * (camera_in_base * delta).inverse();
    const cv::Vec3d d(perturbed.translation[0] - nominal.translation[0],
                      perturbed.translation[1] - nominal.translation[1],
                      wrap(Pose2D::fromPose(perturbed).yaw - Pose2D::fromPose(nominal).yaw));
    sample += d * d.t() * (1.0 / n);
  }
  const int idx[3] = {0, 1, 5};
  for (int r = 0; r < 3; ++r) {
    const double a = analytic(idx[r], idx[r]);
    EXPECT_NEAR(sample(r, r), a, 0.05 * a) << "diagonal " << r;
  }
}

// A fix whose camera tilt is poorly measured (a partial node's few cells: the camera turned about the
// node moves its image little) is conditioned on the odometry's tilt of the base. Each draw: a mount
// error (the calibration's sigma), a camera turned about the node by 1.5 degrees of sigma (the fix's
// stated covariance says so), the odometry's roll and pitch with 0.003 rad of noise. With the prior the
// position error falls several-fold and stays within its covariance (NEES); without, it is the tilt's
// lever. An odometry tilt 20 sigmas off the fix's refuses the fix (a planar flip looks like that).
TEST(Localizer, TiltPriorTakesOutAPartialNodesTiltShiftAmbiguity) {
  const NodeMap map = gridMap(3);
  const GroundNode& node = map.nodes()[45];
  const Pose node_pose = nodeInMap(node, 0.0);
  std::mt19937 rng(17);
  std::normal_distribution<double> n01;
  const double ambiguity_rad = 1.5 * kDeg, odometry_tilt_rad = 0.003, noise_m = 0.001;
  LocalizerParams params;
  const MountUncertainty mount_sigma = params.mount;
  double error2[2] = {0, 0}, nees[2] = {0, 0};
  int used[2] = {0, 0};
  const int draws = 400;
  for (int i = 0; i < draws; ++i) {
    const double yaw = 2 * M_PI * (i + 0.5) / draws;
    Pose base = poseXyzYaw(node.x + 0.6 * std::cos(yaw), node.y + 0.6 * std::sin(yaw), 1.0, yaw);
    base.rotation = base.rotation * Pose::fromRvecTvec({0.02 * n01(rng), 0.02 * n01(rng), 0.0}, {0, 0, 0}).rotation;
    const Pose mount_error = Pose::fromRvecTvec(
        {mount_sigma.rotation_sigma_rad * n01(rng), mount_sigma.rotation_sigma_rad * n01(rng),
         mount_sigma.rotation_sigma_rad * n01(rng)},
        {mount_sigma.position_sigma_m * n01(rng), mount_sigma.position_sigma_m * n01(rng),
         mount_sigma.position_sigma_m * n01(rng)});
    const Pose true_camera_in_node = node_pose.inverse() * base * mount() * mount_error;
    // The fix: turned about the node's x and y (left, node frame) by the ambiguity, plus a little noise.
    const cv::Vec3d turn(ambiguity_rad * n01(rng), ambiguity_rad * n01(rng), 0.0);
    Pose measured = Pose::fromRvecTvec(turn, {0, 0, 0}) * true_camera_in_node;
    measured.translation += cv::Vec3d(noise_m * n01(rng), noise_m * n01(rng), noise_m * n01(rng));
    PoseResult v;
    v.fix = true;
    for (int k = 0; k < 4; ++k) v.camera_in_node.push_back(Pose::rotationZ(k * M_PI / 2) * measured);
    // Its covariance: the ambiguity (d pose / d turn about x, y: position w x p, rotation w) and the noise.
    v.covariance = cv::Matx66d::zeros();
    const cv::Vec3d p = measured.translation;
    for (int axis = 0; axis < 2; ++axis) {
      cv::Vec3d w(0, 0, 0);
      w[axis] = 1.0;
      const cv::Vec3d dp = w.cross(p);
      const cv::Vec6d column(dp[0], dp[1], dp[2], w[0], w[1], w[2]);
      v.covariance += ambiguity_rad * ambiguity_rad * column * column.t();
    }
    for (int k = 0; k < 3; ++k) v.covariance(k, k) += noise_m * noise_m, v.covariance(k + 3, k + 3) += 1e-8;
    v.oriented_by = OrientationSource::kCode;
    v.node_id = node.id;
    v.identified_by = IdentificationSource::kDecoded;
    Pose odometry = poseXyzYaw(0.0, 0.0, 1.0, 0.3);
    odometry.rotation = odometry.rotation * base.tilt() *
                        Pose::fromRvecTvec({odometry_tilt_rad * n01(rng), odometry_tilt_rad * n01(rng), 0.0}, {0, 0, 0})
                            .rotation;
    for (int with = 0; with < 2; ++with) {
      params.use_tilt_prior = with == 1;
      Localizer localizer(map, params);
      const LocalizerResult r = localizer.process({0.0, &v, mount(), true, odometry});
      ASSERT_FALSE(r.candidates.empty()) << r.reason;
      used[with] += r.tilt_prior_used;
      const cv::Vec2d d(r.candidates[0].translation[0] - base.translation[0],
                        r.candidates[0].translation[1] - base.translation[1]);
      error2[with] += d.dot(d) / draws;
      const cv::Matx22d c(r.covariance(0, 0), r.covariance(0, 1), r.covariance(1, 0), r.covariance(1, 1));
      nees[with] += (d.t() * c.inv() * d)(0) / 2.0 / draws;
    }
  }
  const double rms_without = std::sqrt(error2[0]), rms_with = std::sqrt(error2[1]);
  std::printf("position error RMS without the tilt prior %.1f mm (NEES/2 %.2f), with %.1f mm (NEES/2 %.2f), used %d / %d\n",
              1000 * rms_without, nees[0], 1000 * rms_with, nees[1], used[1], draws);
  EXPECT_EQ(used[0], 0);
  EXPECT_GE(used[1], 0.99 * draws);
  EXPECT_GT(rms_without, 0.02);        // the tilt's lever: 1.5 degrees at about 1.2 m
  EXPECT_LT(rms_with, 0.3 * rms_without);
  EXPECT_GT(nees[1], 0.6);
  EXPECT_LT(nees[1], 1.6);
  EXPECT_GT(nees[0], 0.6);
  EXPECT_LT(nees[0], 1.6);

  // An odometry tilt 20 sigmas off the fix's: no pose from it, the candidates as measured.
  PoseResult v;
  v.fix = true;
  const Pose base = poseXyzYaw(node.x + 0.6, node.y, 1.0, 0.0);
  const Pose camera_in_node = node_pose.inverse() * base * mount();
  for (int k = 0; k < 4; ++k) v.camera_in_node.push_back(Pose::rotationZ(k * M_PI / 2) * camera_in_node);
  for (int k = 0; k < 3; ++k) v.covariance(k, k) = 1e-6, v.covariance(k + 3, k + 3) = 1e-6;
  v.oriented_by = OrientationSource::kCode;
  v.node_id = node.id;
  v.identified_by = IdentificationSource::kDecoded;
  Pose odometry = poseXyzYaw(0.0, 0.0, 1.0, 0.0);
  odometry.rotation = odometry.rotation * Pose::fromRvecTvec({0.0, 20 * 0.003, 0.0}, {0, 0, 0}).rotation;
  params.use_tilt_prior = true;
  Localizer localizer(map, params);
  const LocalizerResult r = localizer.process({0.0, &v, mount(), true, odometry});
  EXPECT_EQ(r.reason, "tilt_disagrees_with_odometry");
  EXPECT_FALSE(r.fused);
  EXPECT_FALSE(r.tilt_prior_used);
  ASSERT_FALSE(r.candidates.empty());
  EXPECT_NEAR(r.candidates[0].translation[0], base.translation[0], 1e-9);
  EXPECT_NEAR(r.candidates[0].translation[1], base.translation[1], 1e-9);
}

// The self-confirming failure: the odometry carries an undetected error of one node pitch (here while
// no node is in view) and its sigma stays small. On a regular grid of aligned nodes geometry alone
// cannot see it: the projection names the neighbouring node and the fixes agree with the wrong
// estimate. A frame whose codes decode never publishes the wrong node; from the first decoded node on
// nothing wrong is published (the estimate is untrusted until decoded nodes settle it), and the track
// is right again once the challenger (two decoded nodes agreeing) and a third node have spoken. The
// fixes published meanwhile and the time to the correction are printed.
TEST(Localizer, SelfConfirmingOnePitchErrorIsCaughtAtTheFirstDecodedNode) {
  const NodeMap map = gridMap(4, true);
  Localizer localizer(map, LocalizerParams());
  std::mt19937 rng(21);
  const double pitch = 1.2, error_start = 15.0, error_end = 16.5, first_decoded = 25.0;
  int wrong_before = 0, wrong_decoded = 0, wrong_after = 0, decoded_frames = 0, right_after = 0;
  double corrected_at = -1.0;
  bool started = false, self_confirmed = false;
  for (Frame f : walk(map, 3, 60.0)) {
    // The error in the map's +x, expressed in the odometry frame (rotated by the odometry's heading error).
    const double ramp = std::min(1.0, std::max(0.0, (f.t - error_start) / (error_end - error_start)));
    const double map_yaw = Pose2D::fromPose(f.base_in_map).yaw, odom_yaw = Pose2D::fromPose(f.base_in_odom).yaw;
    const double a = odom_yaw - map_yaw;
    f.base_in_odom.translation += cv::Vec3d(std::cos(a), std::sin(a), 0.0) * (ramp * pitch);
    localizer.observeOdometry(f.t, f.base_in_odom);
    if (f.t > error_start && f.t < error_end) continue;  // no node in view while the error builds
    if (!f.node) continue;
    // Codes read at the start, and for 0.2 s every 3 s from first_decoded on.
    const bool decoded = !started || (f.t >= first_decoded && std::fmod(f.t - first_decoded, 3.0) < 0.2);
    const PoseResult v = vision(f, rng, decoded, decoded ? f.node->id : -1);
    const LocalizerResult r = localizer.process({f.t, &v, mount(), true, f.base_in_odom});
    started = started || r.reason.empty();
    const bool published = r.reason.empty();
    const bool wrong = published && r.node_id != f.node->id;
    if (f.t < first_decoded) {
      wrong_before += wrong;
      self_confirmed = self_confirmed || (wrong && f.t > error_end);
    } else {
      if (decoded) ++decoded_frames, wrong_decoded += wrong;
      wrong_after += wrong;
      if (published && !wrong) {
        ++right_after;
        if (corrected_at < 0) corrected_at = f.t;
      }
    }
  }
  std::printf("one-pitch error: %d wrong poses before the first decoded node (%.0f s of walking), %d decoded frames "
              "after it, wrong on them %d, wrong after it %d; right poses again %.1f s after the first decoded node "
              "(%d right poses after it)\n",
              wrong_before, first_decoded - error_end, decoded_frames, wrong_decoded, wrong_after,
              corrected_at - first_decoded, right_after);
  EXPECT_TRUE(self_confirmed) << "the injected error did not give the self-confirming failure this test is about";
  EXPECT_GT(decoded_frames, 3);
  EXPECT_EQ(wrong_decoded, 0);
  EXPECT_EQ(wrong_after, 0);
  EXPECT_GT(corrected_at, 0) << "the track was never corrected";
  EXPECT_GT(right_after, 30);
}
