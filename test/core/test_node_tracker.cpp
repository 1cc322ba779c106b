// Predict-then-verify tracking (node_tracker.h) on the simulator's walks, geometry only (no render):
// after a fix whose error is drawn from its own covariance, the odometry (2 % scale error, heading
// random walk) carries it forward; the predicted window must hold the true node's cells, half a code
// around each (the renderer's, true map, not the surveyed one), on at least 99.9 % of the predicted frames, and
// the median window must stay under 5 % of the frame.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>
#include <random>

#include "ground_node_localization/localizer.h"
#include "ground_node_localization/node_tracker.h"
#include "ground_node_localization/pipeline.h"
#include "ground_node_localization/sim/renderer.h"
#include "ground_node_localization/sim/walker.h"
#include "ground_node_localization/sim/warehouse.h"
#include "walk_test_support.h"

using namespace ground_node_localization;

namespace {

constexpr double kDeg = M_PI / 180.0;

struct WindowScore {
  int frames_with_whole_node = 0;  // truth: a node wholly in view
  int predicted = 0;               // a valid prediction
  int predicted_with_truth = 0;    // ... whose target is wholly in view in truth
  int contained = 0;               // ... whose window holds all four true corners
  int wrong_target = 0;            // a valid prediction whose node is not in view at all
  int reach_not_in_view = 0;       // ... but the target was only within the search's reach of the view
                                   // (cells_reachable): a node entering after a gap, tried and not there
  std::vector<double> fractions;   // window area / frame area
};

// Every true cell, with half a code around it, inside the window.
bool windowHoldsCells(const cv::Rect& window, const sim::NodeInView& truth) {
  const double half = 0.5 * truth.code_px;
  for (const auto& c : truth.cell_centres)
    for (const cv::Point2d& corner : {cv::Point2d(c[0] - half, c[1] - half), cv::Point2d(c[0] + half, c[1] + half)})
      if (!window.contains(cv::Point(static_cast<int>(std::floor(corner.x)), static_cast<int>(std::floor(corner.y)))))
        return false;
  return true;
}

// One scenario: a fix every `fix_every_s` (on the frames with a whole node), the prediction on every
// frame between.
void scoreScenario(const std::string& scenario, std::uint64_t seed, double fix_every_s, WindowScore* score) {
  const NodeModel model;
  auto warehouse = std::make_shared<sim::Warehouse>(sim::WarehouseOptions(), model, seed);
  const NodeMap surveyed = warehouse->surveyedMap();
  const sim::CameraIntrinsics optics = sim::CameraIntrinsics::referenceDevice();
  const CameraModel camera(sim::toCalibration(optics));
  const sim::Renderer renderer(warehouse, optics);
  sim::WalkOptions options;
  options.duration_s = 30.0;
  const sim::Walk walk(*warehouse, sim::scenarioByName(scenario), options, seed);
  const std::vector<sim::OdometrySample> vo = sim::simulateOdometry(walk, sim::OdometryOptions(), seed);
  const Pose camera_in_base = sim::toCorePose(options.mount);
  TrackerParams params;

  std::mt19937 rng(static_cast<unsigned>(seed));
  std::normal_distribution<double> n01;
  // The fix's covariance (what the Localizer anchors with after a fused fix) and an error drawn from it.
  const double fix_sigma_m = 0.004, fix_yaw_sigma = 0.4 * kDeg;
  TrackState state;
  bool anchored = false;
  double last_fix = -1e9;
  for (std::size_t i = 1; i < vo.size(); i += 2) {  // 15 frames/s of a 30 Hz odometry
    const double t = vo[i].t_s;
    const sim::Pose camera_true = walk.cameraInMap(t);
    const std::vector<sim::NodeInView> views = renderer.nodesInView([&](double) { return camera_true; });
    const sim::NodeInView* whole = nullptr;
    for (const auto& v : views)
      if (v.whole && (!whole || v.distance_m < whole->distance_m)) whole = &v;
    const Pose base_in_odom = sim::toCorePose(vo[i].odom_to_vest);
    if (anchored) {
      const Pose before = sim::toCorePose(vo[i - 1].odom_to_vest);
      const TrackPrediction p = predictNodes(state, t, base_in_odom, &before, t - vo[i - 1].t_s, camera_in_base,
                                             camera, surveyed, params);
      if (whole) ++score->frames_with_whole_node;
      if (p.valid) {
        ++score->predicted;
        score->fractions.push_back(p.window_fraction);
        const PredictedNode& target = *p.targetNode();
        const sim::NodeInView* truth = nullptr;
        for (const auto& v : views)
          if (v.id == target.node_id) truth = &v;
        if (!truth && !target.whole_in_view && target.cells_in_view < params.min_cells) {
          ++score->reach_not_in_view;
        } else if (!truth) {
          ++score->wrong_target;
        } else if (truth->whole) {
          ++score->predicted_with_truth;
          const bool inside = windowHoldsCells(target.window, *truth);
          score->contained += inside;
          if (!inside) {
            const sim::Pose vest = walk.vestInMap(t);
            const cv::Matx33d& c = p.wearer.covariance;
            std::printf("  %s t=%.2f: node %lld outside its window (%d,%d %dx%d), centre sigma %.1f px, centre error "
                        "%.1f %.1f px; wearer error x %.1f y %.1f mm yaw %.2f deg (sigma %.1f %.1f mm %.2f deg), "
                        "height error %.1f mm, fix age %.2f s\n",
                        scenario.c_str(), t, target.node_id, target.window.x, target.window.y, target.window.width,
                        target.window.height, std::sqrt(target.centre_covariance(0, 0) + target.centre_covariance(1, 1)),
                        truth->centre[0] - target.centre_px.x, truth->centre[1] - target.centre_px.y,
                        1e3 * (p.wearer.base_in_map.x - vest.t[0]), 1e3 * (p.wearer.base_in_map.y - vest.t[1]),
                        std::remainder(p.wearer.base_in_map.yaw - vest.yaw(), 2 * M_PI) / kDeg, 1e3 * std::sqrt(c(0, 0)),
                        1e3 * std::sqrt(c(1, 1)), std::sqrt(c(2, 2)) / kDeg,
                        1e3 * (base_in_odom.translation[2] + state.odom_origin_z_m - vest.t[2]), p.wearer.fix_age_s);
          }
        }
      }
    }
    // A fix: on a frame with a whole node, every fix_every_s.
    if (whole && t - last_fix >= fix_every_s) {
      const sim::Pose vest = walk.vestInMap(t);
      state.trusted = true;
      state.anchor_stamp_s = t;
      state.anchor_base_in_map = {vest.t[0] + fix_sigma_m * n01(rng), vest.t[1] + fix_sigma_m * n01(rng),
                                  vest.yaw() + fix_yaw_sigma * n01(rng)};
      state.anchor_covariance = cv::Matx33d::diag({fix_sigma_m * fix_sigma_m, fix_sigma_m * fix_sigma_m,
                                                   fix_yaw_sigma * fix_yaw_sigma});
      state.anchor_base_in_odom = Pose2D::fromPose(base_in_odom);
      state.odom_origin_z_m = vest.t[2] - base_in_odom.translation[2] + 0.003 * n01(rng);
      state.anchor_odom_z_m = base_in_odom.translation[2];
      anchored = true;
      last_fix = t;
    }
  }
}

}  // namespace

TEST(NodeTracker, WindowHoldsTheTrueNodeAndStaysSmall) {
  WindowScore total;
  for (const char* scenario : {"slow", "fast", "backward", "crouch", "mixed"}) {
    for (double fix_every_s : {0.0, 1.0}) {  // every frame with a node, and after a second of odometry alone
      WindowScore s;
      scoreScenario(scenario, 21, fix_every_s, &s);
      std::printf("%-8s fix every %.1f s: frames with a whole node %d, predicted %d (truth whole %d, contained %d, "
                  "wrong target %d, a node within reach not in view %d)\n",
                  scenario, fix_every_s, s.frames_with_whole_node, s.predicted, s.predicted_with_truth,
                  s.contained, s.wrong_target, s.reach_not_in_view);
      total.frames_with_whole_node += s.frames_with_whole_node;
      total.predicted += s.predicted;
      total.predicted_with_truth += s.predicted_with_truth;
      total.contained += s.contained;
      total.wrong_target += s.wrong_target;
      total.reach_not_in_view += s.reach_not_in_view;
      total.fractions.insert(total.fractions.end(), s.fractions.begin(), s.fractions.end());
    }
  }
  ASSERT_GT(total.predicted_with_truth, 1000);
  const double contained = static_cast<double>(total.contained) / total.predicted_with_truth;
  std::nth_element(total.fractions.begin(), total.fractions.begin() + total.fractions.size() / 2, total.fractions.end());
  const double median = total.fractions[total.fractions.size() / 2];
  std::printf("all: predicted %d, contained %.4f, median window %.4f of the frame, wrong target %d, a node within "
              "reach not in view %d\n", total.predicted, contained, median, total.wrong_target, total.reach_not_in_view);
  EXPECT_GE(contained, 0.999);
  EXPECT_LT(median, 0.05);
  EXPECT_EQ(total.wrong_target, 0);
  EXPECT_LE(total.reach_not_in_view, 0.005 * total.predicted);  // tried for nothing: rare
}

TEST(NodeTracker, NoPredictionWhileUntrustedOrDisabled) {
  const NodeModel model;
  const NodeMap map("map", 0.0, model, {{1, 0.0, 0.0, 0.0}});
  const CameraModel camera(sim::toCalibration(sim::CameraIntrinsics::referenceDevice()));
  TrackState state;
  state.trusted = false;
  state.reason = "odometry_jump";
  TrackerParams params;
  const Pose identity;
  TrackPrediction p = predictNodes(state, 1.0, identity, nullptr, 0.0, identity, camera, map, params);
  EXPECT_FALSE(p.valid);
  EXPECT_EQ(p.reason, "untrusted: odometry_jump");
  state.trusted = true;
  params.enabled = false;
  p = predictNodes(state, 1.0, identity, nullptr, 0.0, identity, camera, map, params);
  EXPECT_FALSE(p.valid);
  EXPECT_EQ(p.reason, "disabled");
}

namespace {

struct VerifyScore {
  int predicted = 0, tracked_fixes = 0, wrong = 0;
  int pitch_off = 0;              ///< fixes whose cells lie a large part of a pitch from the rendered ones
  double max_error_m = 0.0;
  double max_cell_error_pitches = 0.0;  ///< worst used cell's distance to its rendered centre, in cell pitches
};

// Rendered frames of a walk; each predicted from an anchor 0.4 s earlier whose error is drawn from its
// covariance and then shifted by each of `offsets_sigmas` sigmas (x and y; one render per frame for
// all); verification only (no search).
std::vector<VerifyScore> verifyWalk(const std::string& scenario, std::uint64_t seed,
                                    const std::vector<double>& offsets_sigmas, int frames) {
  const test_support::RenderedWalk w(scenario, seed, 4.0 + frames / 15.0);
  const auto& vo = w.vo;
  PipelineParams params;
  params.tracker.search_on_miss = false;
  Pipeline pipeline(w.surveyed, w.camera, params);
  std::mt19937 rng(static_cast<unsigned>(seed));
  std::normal_distribution<double> n01;
  const double sigma_m = 0.004, yaw_sigma = 0.4 * kDeg;
  std::vector<VerifyScore> scores(offsets_sigmas.size());
  for (int f = 0; f < frames; ++f) {
    const std::size_t i = 2 * static_cast<std::size_t>(f) + 60;  // from 2 s on, 15 frames/s; anchor 12 samples back
    if (i >= vo.size()) break;
    const std::size_t anchor = i - 12;
    const double t = vo[i].t_s;
    const double ex = n01(rng), ey = n01(rng), eyaw = n01(rng);
    const Pose odom = sim::toCorePose(vo[i].odom_to_vest), before = sim::toCorePose(vo[i - 1].odom_to_vest);
    sim::RenderedFrame frame;
    for (std::size_t o = 0; o < offsets_sigmas.size(); ++o) {
      VerifyScore& score = scores[o];
      const TrackState state = w.anchorAt(anchor, sigma_m * (ex + offsets_sigmas[o]), sigma_m * (ey + offsets_sigmas[o]),
                                          yaw_sigma * eyaw, sigma_m, yaw_sigma);
      const TrackPrediction prediction = predictNodes(state, t, odom, &before, t - vo[i - 1].t_s,
                                                      sim::toCorePose(w.options.mount), w.camera, w.surveyed,
                                                      params.tracker);
      if (!prediction.valid) continue;
      ++score.predicted;
      if (frame.image.empty()) {
        const double exposure_s = w.scenario.conditions.exposure_ms * 1e-3;
        const sim::ExposurePath path = [&](double x) { return w.walk.cameraInMap(t - exposure_s / 2 + x * exposure_s); };
        frame = w.renderer.render(path, w.scenario.conditions, 1000 + f);
      }
      const PipelineResult r = pipeline.process(frame.image, &prediction);
      if (!r.fix) continue;
      EXPECT_EQ(r.found_by, FoundBy::kTracking);
      ++score.tracked_fixes;
      // The fix names the predicted node: it must be the node the camera sees there.
      const sim::NodeInView* truth = nullptr;
      for (const auto& n : frame.nodes)
        if (n.id == r.predicted_node_id) truth = &n;
      if (!truth) {
        ++score.wrong;
        continue;
      }
      const double error = cv::norm(r.pose.camera_in_node[0].translation - truth->camera_in_node.t);
      score.max_error_m = std::max(score.max_error_m, error);
      if (error > 0.05) ++score.wrong;
      // A lattice one pitch off gives a pose a pitch (30 mm) off, under the wrong-pose bound above: the
      // cells themselves tell (each used cell against its rendered centre, smeared cells included).
      const double pitch_px = 0.25 * (cv::norm(truth->cell_centres[1] - truth->cell_centres[0]) +
                                      cv::norm(truth->cell_centres[2] - truth->cell_centres[1]) +
                                      cv::norm(truth->cell_centres[3] - truth->cell_centres[0]) +
                                      cv::norm(truth->cell_centres[6] - truth->cell_centres[3]));
      double worst_px = 0;
      for (int k = 0; k < 9; ++k)
        if (r.pose.cells_used[k])
          worst_px = std::max(worst_px, cv::norm(cv::Vec2d(r.pose.image_points[k].x, r.pose.image_points[k].y) -
                                                 truth->cell_centres[k]));
      score.max_cell_error_pitches = std::max(score.max_cell_error_pitches, worst_px / pitch_px);
      if (worst_px > 0.4 * pitch_px) ++score.pitch_off;
    }
  }
  return scores;
}

}  // namespace

// Verification alone, on rendered frames: the predicted node is found where the prediction puts it,
// with the right pose (candidate 0: the prediction labels the cells), and never a wrong node, also
// when the prediction is off by 3 sigma.
TEST(NodeTracker, VerificationFindsThePredictedNodeNeverAWrongOne) {
  const std::vector<double> offsets = {0.0, 3.0};
  std::vector<VerifyScore> totals(offsets.size());
  for (const char* scenario : {"slow", "fast"}) {
    const std::vector<VerifyScore> scores = verifyWalk(scenario, 31, offsets, 45);
    for (std::size_t o = 0; o < offsets.size(); ++o) {
      const VerifyScore& s = scores[o];
      std::printf("%s, prediction offset %.0f sigma: predicted %d, tracked fixes %d, wrong %d, a pitch off %d, max "
                  "error %.1f mm, worst cell %.2f pitch\n", scenario, offsets[o], s.predicted, s.tracked_fixes, s.wrong,
                  s.pitch_off, 1e3 * s.max_error_m, s.max_cell_error_pitches);
      totals[o].predicted += s.predicted;
      totals[o].tracked_fixes += s.tracked_fixes;
      totals[o].wrong += s.wrong;
      totals[o].pitch_off += s.pitch_off;
    }
  }
  for (std::size_t o = 0; o < offsets.size(); ++o) {
    ASSERT_GT(totals[o].predicted, 40);
    EXPECT_EQ(totals[o].wrong, 0) << "offset " << offsets[o];
    EXPECT_EQ(totals[o].pitch_off, 0) << "offset " << offsets[o] << ": a lattice one pitch off was taken";
    EXPECT_GE(totals[o].tracked_fixes, 0.85 * totals[o].predicted) << "offset " << offsets[o];
  }
}

namespace {

struct AnchorScore {
  int anchored = 0;            // valid predictions whose target came from the last fix's camera
  int with_truth = 0;          // ... whose target the renderer shows wholly in view
  int contained = 0;           // ... with every true cell, half a code around it, in the window
  int within_gate = 0;         // ... whose true centre is within window_sigmas (gridMatchesPrediction's gate)
  std::vector<double> sigma_px, planar_sigma_px, fraction, planar_fraction;
  std::vector<double> nees2;   // the true centre's error over the predicted covariance (2 dof), / 2
};

// The full loop (Pipeline with tracking, Localizer, the prediction from the state after the previous
// frame) on a rendered walk. Each prediction is made twice from the same state, anchored on the last
// fix's camera and from the planar pose; the anchored target is scored against the rendered truth.
void scoreAnchoredWalk(const std::string& scenario, std::uint64_t seed, int frames, AnchorScore* score) {
  const test_support::RenderedWalk w(scenario, seed, frames / 15.0 + 0.5);
  const auto& vo = w.vo;
  PipelineParams params;
  params.tracker.exposure_s = w.scenario.conditions.exposure_ms * 1e-3;
  TrackerParams planar = params.tracker;
  planar.anchor_on_last_fix = false;
  Pipeline pipeline(w.surveyed, w.camera, params);
  Localizer localizer(w.surveyed, LocalizerParams());
  const Pose camera_in_base = sim::toCorePose(w.options.mount);
  std::size_t next_vo = 0;
  double previous = -1.0;
  for (int f = 0; f < frames; ++f) {
    const std::size_t i = 2 * static_cast<std::size_t>(f) + 1;
    if (i >= vo.size()) break;
    const double t = vo[i].t_s;
    const Pose odom = sim::toCorePose(vo[i].odom_to_vest), before = sim::toCorePose(vo[i - 1].odom_to_vest);
    for (; next_vo < vo.size() && vo[next_vo].t_s <= t; ++next_vo)
      localizer.observeOdometry(vo[next_vo].t_s, sim::toCorePose(vo[next_vo].odom_to_vest));
    if (f == 0) {
      const sim::Pose vest = w.walk.vestInMap(t);
      localizer.setInitialPose(t, {vest.t[0], vest.t[1], vest.yaw()}, cv::Matx33d::diag({1e-4, 1e-4, 1e-4}), odom);
    }
    const TrackState state = localizer.trackState(previous);
    const TrackPrediction p =
        predictNodes(state, t, odom, &before, t - vo[i - 1].t_s, camera_in_base, w.camera, w.surveyed, params.tracker);
    const double exposure_s = w.scenario.conditions.exposure_ms * 1e-3;
    const sim::ExposurePath path = [&](double x) { return w.walk.cameraInMap(t - exposure_s / 2 + x * exposure_s); };
    const sim::RenderedFrame frame = w.renderer.render(path, w.scenario.conditions, 3000 + f);
    if (p.valid && p.targetNode()->from_last_fix) {
      ++score->anchored;
      const PredictedNode& target = *p.targetNode();
      const sim::NodeInView* truth = nullptr;
      for (const auto& n : frame.nodes)
        if (n.id == target.node_id && n.whole) truth = &n;
      if (truth) {
        ++score->with_truth;
        score->contained += windowHoldsCells(target.window, *truth);
        NodeGrid at_truth;
        at_truth.found = true;
        at_truth.lattice_px[4] = cv::Point2f(static_cast<float>(truth->cell_centres[4][0]),
                                             static_cast<float>(truth->cell_centres[4][1]));
        score->within_gate += gridMatchesPrediction(at_truth, target, params.tracker);
        const cv::Vec2d e(truth->cell_centres[4][0] - target.cells_px[4].x, truth->cell_centres[4][1] - target.cells_px[4].y);
        const cv::Matx22d& c = target.centre_covariance;
        score->nees2.push_back(0.5 * (e.t() * c.inv() * e)(0));
        const double frame_area = static_cast<double>(w.camera.imageSize().area());
        score->sigma_px.push_back(std::sqrt(c(0, 0) + c(1, 1)));
        score->fraction.push_back(clipToImage(target.window, w.camera.imageSize()).area() / frame_area);
        // The same node from the same state, without the fix's camera.
        const TrackPrediction q =
            predictNodes(state, t, odom, &before, t - vo[i - 1].t_s, camera_in_base, w.camera, w.surveyed, planar);
        for (const PredictedNode& n : q.nodes)
          if (n.node_id == target.node_id) {
            score->planar_sigma_px.push_back(std::sqrt(n.centre_covariance(0, 0) + n.centre_covariance(1, 1)));
            score->planar_fraction.push_back(clipToImage(n.window, w.camera.imageSize()).area() / frame_area);
          }
      }
    }
    const PipelineResult r = pipeline.process(frame.image, p.valid ? &p : nullptr);
    if (r.fix) localizer.process({t, &r.pose, camera_in_base, true, odom});
    previous = t;
  }
}

double medianOf(std::vector<double> v) {
  if (v.empty()) return NAN;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

}  // namespace

// The last fix's node predicted from that fix's camera (TrackState::camera_anchor), through the real
// Pipeline and Localizer on rendered walks: the window still holds the true node, the true centre lies
// within the verification gate, the predicted covariance matches the centre's error (NEES), and the
// window is far smaller than the planar prediction's from the same state.
TEST(NodeTracker, PredictionFromTheLastFixHoldsTheNodeInASmallerWindow) {
  AnchorScore total;
  for (const char* scenario : {"fast", "crouch"}) {
    AnchorScore s;
    scoreAnchoredWalk(scenario, 23, 80, &s);
    std::printf("%s: anchored predictions %d, with the node whole %d, window holds it %d, within the gate %d; centre "
                "sigma median %.2f px (planar %.2f px), window median %.3f %% of the frame (planar %.3f %%), NEES/2 "
                "median %.2f\n",
                scenario, s.anchored, s.with_truth, s.contained, s.within_gate, medianOf(s.sigma_px),
                medianOf(s.planar_sigma_px), 100 * medianOf(s.fraction), 100 * medianOf(s.planar_fraction),
                medianOf(s.nees2));
    total.anchored += s.anchored;
    total.with_truth += s.with_truth;
    total.contained += s.contained;
    total.within_gate += s.within_gate;
    for (std::vector<double> AnchorScore::*v : {&AnchorScore::sigma_px, &AnchorScore::planar_sigma_px,
                                                &AnchorScore::fraction, &AnchorScore::planar_fraction,
                                                &AnchorScore::nees2})
      (total.*v).insert((total.*v).end(), (s.*v).begin(), (s.*v).end());
  }
  double nees_mean = 0;
  for (double v : total.nees2) nees_mean += v / total.nees2.size();
  std::printf("all: anchored %d, whole %d, contained %d, within the gate %d; sigma median %.2f px (planar %.2f px); "
              "NEES/2 mean %.2f\n", total.anchored, total.with_truth, total.contained, total.within_gate,
              medianOf(total.sigma_px), medianOf(total.planar_sigma_px), nees_mean);
  ASSERT_GT(total.with_truth, 90);
  EXPECT_EQ(total.contained, total.with_truth);
  EXPECT_GE(total.within_gate, 0.99 * total.with_truth);
  EXPECT_LT(medianOf(total.sigma_px), 0.5 * medianOf(total.planar_sigma_px));
  EXPECT_LT(medianOf(total.fraction), medianOf(total.planar_fraction));
  // Conservative by design: the odometry's relative error is modelled on all three axes (the simulator's
  // tilt has none), so NEES/2 sits well under 1; over 3 the window would claim too much.
  EXPECT_GT(nees_mean, 0.05);
  EXPECT_LT(nees_mean, 3.0);
}
