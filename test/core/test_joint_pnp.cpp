// Several nodes in view (issue 13, item 4): PoseEstimator::estimateJoint solves one PnP over the cells
// of every predicted node verified in the frame (surveyed positions from the map). On rendered walks
// over a denser node grid (0.5 m, so that two or three nodes share the view of the reference
// device), the same frames are run with max_joint_nodes 3 and 1, from the same prediction, and
// scored against the truth: the camera's position in the map (the estimate placed by the surveyed
// map, the truth by the true one, so the survey's error counts), and the covariance that the
// Localizer would use for it (the PnP's plus the survey's share: per node through
// in the joint fix's covariance already; the target's own added for a one-node fix).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>
#include <random>

#include "ground_node_localization/node_tracker.h"
#include "ground_node_localization/pipeline.h"
#include "ground_node_localization/pose_estimator.h"
#include "ground_node_localization/sim/renderer.h"
#include "ground_node_localization/sim/walker.h"
#include "ground_node_localization/sim/warehouse.h"
#include "ground_node_localization/wearer_pose.h"
#include "walk_test_support.h"

using namespace ground_node_localization;

namespace {

constexpr double kDeg = M_PI / 180.0;

struct Scored {
  double error_m = 0.0;  // camera position in the map, xy
  double sigma_m = 0.0;  // largest xy position sigma of the covariance the Localizer would use
  double nees = 0.0;     // xy, 2 degrees of freedom
};

struct WalkScore {
  int predicted = 0;           // frames with a valid prediction
  int with_others = 0;         // ... of which at least one other node was a joint candidate
  int joint_fixes = 0;         // joint variant: fixes from more than one node
  int single_fixes = 0;        // one-node variant: fixes on those same frames
  int wrong = 0;               // a fix more than 5 cm off (a wrong node or a lattice a pitch off)
  std::vector<Scored> joint, single;  // frames where both variants gave a fix and the joint one used several nodes
};

// xy error in the target's surveyed frame and the covariance that goes with it.
Scored score(const PoseResult& pose, const GroundNode& surveyed_target, const Pose& true_camera_in_map,
             const SurveyUncertainty& survey) {
  const Pose target_in_map = nodeInMap(surveyed_target, 0.0);
  const Pose estimate = target_in_map * pose.camera_in_node[0];
  const cv::Vec3d error = target_in_map.rotation.t() * (estimate.translation - true_camera_in_map.translation);
  cv::Matx66d c = pose.covariance;
  const cv::Matx33d per_node = cv::Matx33d::diag({survey.position_sigma_m * survey.position_sigma_m,
                                                  survey.position_sigma_m * survey.position_sigma_m,
                                                  survey.yaw_sigma_rad * survey.yaw_sigma_rad});
  if (!pose.survey_in_covariance) {
    // The target surveyed off by (dx, dy, dyaw) moves the camera rigidly with it.
    const cv::Vec3d p = pose.camera_in_node[0].translation;
    cv::Matx<double, 6, 3> a = cv::Matx<double, 6, 3>::zeros();
    a(0, 0) = 1, a(0, 2) = -p[1], a(1, 1) = 1, a(1, 2) = p[0], a(5, 2) = 1;
    c += a * per_node * a.t();
  }
  const cv::Matx22d cxy(c(0, 0), c(0, 1), c(1, 0), c(1, 1));
  const cv::Vec2d e(error[0], error[1]);
  Scored out;
  out.error_m = cv::norm(e);
  out.sigma_m = largestPositionSigma(cxy(0, 0), cxy(0, 1), cxy(1, 1));
  out.nees = (e.t() * cxy.inv() * e)(0);
  return out;
}

WalkScore jointWalk(const std::string& scenario, std::uint64_t seed, int frames) {
  sim::WarehouseOptions world;
  world.node_spacing_m = 0.5;
  const test_support::RenderedWalk w(scenario, seed, 4.0 + frames / 15.0, world);
  const auto& vo = w.vo;
  PipelineParams joint_params;
  joint_params.tracker.search_on_miss = false;
  joint_params.tracker.max_joint_nodes = 3;
  PipelineParams single_params = joint_params;
  single_params.tracker.max_joint_nodes = 1;
  Pipeline joint_pipeline(w.surveyed, w.camera, joint_params), single_pipeline(w.surveyed, w.camera, single_params);
  const SurveyUncertainty survey;  // the Localizer's default, the simulator's survey sigmas
  std::mt19937 rng(static_cast<unsigned>(seed));
  std::normal_distribution<double> n01;
  const double sigma_m = 0.004, yaw_sigma = 0.4 * kDeg;
  WalkScore out;
  for (int f = 0; f < frames; ++f) {
    const std::size_t i = 2 * static_cast<std::size_t>(f) + 60;  // from 2 s on, 15 frames/s; anchor 12 samples back
    if (i >= vo.size()) break;
    const double t = vo[i].t_s;
    const Pose odom = sim::toCorePose(vo[i].odom_to_vest), before = sim::toCorePose(vo[i - 1].odom_to_vest);
    const double ex = n01(rng), ey = n01(rng), eyaw = n01(rng);
    const TrackState state = w.anchorAt(i - 12, sigma_m * ex, sigma_m * ey, yaw_sigma * eyaw, sigma_m, yaw_sigma);
    const TrackPrediction prediction = predictNodes(state, t, odom, &before, t - vo[i - 1].t_s,
                                                    sim::toCorePose(w.options.mount), w.camera, w.surveyed,
                                                    joint_params.tracker);
    if (!prediction.valid) continue;
    ++out.predicted;
    if (jointNodeIndices(prediction, w.camera.imageSize(), joint_params.tracker).empty()) continue;
    ++out.with_others;
    const double exposure_s = w.scenario.conditions.exposure_ms * 1e-3;
    const sim::ExposurePath path = [&](double x) { return w.walk.cameraInMap(t - exposure_s / 2 + x * exposure_s); };
    const sim::RenderedFrame frame = w.renderer.render(path, w.scenario.conditions, 2000 + f);
    const PipelineResult joint = joint_pipeline.process(frame.image, &prediction);
    const PipelineResult single = single_pipeline.process(frame.image, &prediction);
    const sim::Pose truth = w.walk.cameraInMap(t);
    const Pose true_camera_in_map{truth.R, truth.t};
    const GroundNode* target = w.surveyed.find(prediction.targetNode()->node_id);
    if (!target) continue;
    out.single_fixes += single.fix;
    out.joint_fixes += joint.fix && !joint.pose.joint_node_ids.empty();
    for (const PipelineResult* r : {&joint, &single})
      if (r->fix && score(r->pose, *target, true_camera_in_map, survey).error_m > 0.05) ++out.wrong;
    if (joint.fix && single.fix && !joint.pose.joint_node_ids.empty()) {
      EXPECT_EQ(joint.pose.joint_target_id, target->id);
      EXPECT_TRUE(joint.pose.survey_in_covariance);
      out.joint.push_back(score(joint.pose, *target, true_camera_in_map, survey));
      out.single.push_back(score(single.pose, *target, true_camera_in_map, survey));
    }
  }
  return out;
}

double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

}  // namespace

// One PnP over every node in view: never a wrong fix, the error no larger than the one-node fix's,
// the covariance smaller (the gain shows) and still honest (NEES).
TEST(JointPnp, SeveralNodesInViewGiveOneBetterFix) {
  WalkScore total;
  for (const char* scenario : {"slow", "fast"}) {
    const WalkScore s = jointWalk(scenario, 41, 60);
    std::printf("%s: predicted %d, with other nodes %d, joint fixes %d, one-node fixes %d, wrong %d\n", scenario,
                s.predicted, s.with_others, s.joint_fixes, s.single_fixes, s.wrong);
    total.predicted += s.predicted;
    total.with_others += s.with_others;
    total.joint_fixes += s.joint_fixes;
    total.single_fixes += s.single_fixes;
    total.wrong += s.wrong;
    total.joint.insert(total.joint.end(), s.joint.begin(), s.joint.end());
    total.single.insert(total.single.end(), s.single.begin(), s.single.end());
  }
  auto column = [](const std::vector<Scored>& v, double Scored::*field) {
    std::vector<double> out;
    for (const auto& s : v) out.push_back(s.*field);
    return out;
  };
  auto mean = [](const std::vector<double>& v) {
    double sum = 0;
    for (double x : v) sum += x;
    return v.empty() ? 0.0 : sum / v.size();
  };
  const std::vector<double> je = column(total.joint, &Scored::error_m), se = column(total.single, &Scored::error_m);
  const std::vector<double> js = column(total.joint, &Scored::sigma_m), ss = column(total.single, &Scored::sigma_m);
  const double joint_nees = 0.5 * mean(column(total.joint, &Scored::nees));
  const double single_nees = 0.5 * mean(column(total.single, &Scored::nees));
  std::printf("both fixed, joint from several nodes: %zu frames\n"
              "  error median / max: joint %.2f / %.2f mm, one node %.2f / %.2f mm\n"
              "  sigma median: joint %.2f mm, one node %.2f mm\n"
              "  NEES/2: joint %.2f, one node %.2f\n",
              total.joint.size(), 1e3 * median(je), 1e3 * *std::max_element(je.begin(), je.end()), 1e3 * median(se),
              1e3 * *std::max_element(se.begin(), se.end()), 1e3 * median(js), 1e3 * median(ss), joint_nees, single_nees);
  ASSERT_GE(total.with_others, 40) << "the denser grid should put several nodes in view";
  EXPECT_GE(total.joint_fixes, 0.7 * total.with_others);
  EXPECT_EQ(total.wrong, 0);
  ASSERT_GE(total.joint.size(), 30u);
  EXPECT_LE(median(je), 1.0 * median(se)) << "the joint fix is no worse than the target's alone";
  EXPECT_LE(median(js), 0.9 * median(ss)) << "the covariance shows the gain";
  EXPECT_GT(joint_nees, 0.3);
  EXPECT_LT(joint_nees, 2.5);
}

// A neighbour verified one cell pitch off (its lattice shifted along the node's x) must leave the
// joint fit, whose result is then the target's own; with its true cells it stays. Cells from the
// renderer's truth (no image: a labelled grid needs none), several frames of a walk.
TEST(JointPnp, ANeighbourAPitchOffIsLeftOut) {
  const NodeModel model;
  sim::WarehouseOptions world;
  world.node_spacing_m = 0.5;
  auto warehouse = std::make_shared<sim::Warehouse>(world, model, 43);
  const NodeMap surveyed = warehouse->surveyedMap();
  const sim::CameraIntrinsics optics = sim::CameraIntrinsics::referenceDevice();
  const CameraModel camera(sim::toCalibration(optics));
  const sim::Renderer renderer(warehouse, optics);
  sim::WalkOptions options;
  options.duration_s = 12.0;
  const sim::Walk walk(*warehouse, sim::scenarioByName("slow"), options, 43);
  PoseEstimator estimator(model, &surveyed, PoseEstimatorParams());
  const SurveyUncertainty survey;
  const cv::Mat blank(camera.imageSize(), CV_8UC1, cv::Scalar(128));
  auto labelled = [](const sim::NodeInView& view, cv::Point2f offset) {
    NodeGrid grid;
    grid.found = grid.labelled = true;
    grid.min_cells = 5;
    for (int k = 0; k < 9; ++k)
      grid.lattice_px[k] = cv::Point2f(static_cast<float>(view.cell_centres[k][0]), static_cast<float>(view.cell_centres[k][1])) + offset;
    return grid;
  };
  int frames = 0, joint_with_truth = 0, joint_with_shifted = 0;
  for (double t = 1.0; t < options.duration_s - 0.5; t += 0.1) {
    const sim::Pose camera_true = walk.cameraInMap(t);
    const std::vector<sim::NodeInView> views = renderer.nodesInView([&](double) { return camera_true; });
    std::vector<const sim::NodeInView*> whole;
    for (const auto& v : views)
      if (v.whole) whole.push_back(&v);
    if (whole.size() < 2) continue;
    ++frames;
    const NodeGrid target = labelled(*whole[0], {0, 0});
    const cv::Point2f pitch(static_cast<float>(whole[1]->cell_centres[5][0] - whole[1]->cell_centres[4][0]),
                            static_cast<float>(whole[1]->cell_centres[5][1] - whole[1]->cell_centres[4][1]));
    const PoseResult truth = estimator.estimateJoint(blank, camera, target, whole[0]->id,
                                                     {{whole[1]->id, labelled(*whole[1], {0, 0})}}, survey);
    const PoseResult shifted = estimator.estimateJoint(blank, camera, target, whole[0]->id,
                                                       {{whole[1]->id, labelled(*whole[1], pitch)}}, survey);
    const PoseResult single = estimator.estimate(blank, camera, target);
    ASSERT_TRUE(truth.fix && shifted.fix && single.fix);
    joint_with_truth += !truth.joint_node_ids.empty();
    joint_with_shifted += !shifted.joint_node_ids.empty();
    if (shifted.joint_node_ids.empty()) {
      EXPECT_LT(cv::norm(shifted.camera_in_node[0].translation - single.camera_in_node[0].translation), 1e-9);
      EXPECT_FALSE(shifted.survey_in_covariance);
    }
  }
  std::printf("frames with two whole nodes %d: joint with the true cells %d, with a neighbour a pitch off %d\n", frames,
              joint_with_truth, joint_with_shifted);
  ASSERT_GE(frames, 10);
  EXPECT_EQ(joint_with_truth, frames);
  EXPECT_EQ(joint_with_shifted, 0);
}
