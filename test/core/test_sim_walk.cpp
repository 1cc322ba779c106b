// Simulator world and motion: warehouse layout, surveyed map error, the walker's scenarios,
// the start over a readable node, and the visual odometry's drift (plain gtest, few renders).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <memory>
#include <numeric>
#include <set>
#include <stdexcept>
#include <vector>

#include "ground_node_localization/sim/statistics.h"
#include "ground_node_localization/sim/walker.h"

namespace sim = ground_node_localization::sim;
using ground_node_localization::GroundNode;
using ground_node_localization::NodeModel;

namespace {

constexpr double kDeg = M_PI / 180.0;

double standardDeviation(const std::vector<double>& v) {
  const double mean = std::accumulate(v.begin(), v.end(), 0.0) / v.size();
  double sum = 0;
  for (double x : v) sum += (x - mean) * (x - mean);
  return std::sqrt(sum / (v.size() - 1));
}

double mean(const std::vector<double>& v) { return std::accumulate(v.begin(), v.end(), 0.0) / v.size(); }

std::shared_ptr<sim::Warehouse> defaultWarehouse(std::uint64_t seed = 1) {
  return std::make_shared<sim::Warehouse>(sim::WarehouseOptions(), NodeModel(), seed);
}

}  // namespace

TEST(SimWarehouse, GridWithPlacementErrorScatteredIdsMostlyRightAngles) {
  sim::WarehouseOptions options;
  options.length_m = 60;
  options.width_m = 60;
  options.node_spacing_m = 1.0;
  const sim::Warehouse warehouse(options, NodeModel(), 3);
  const auto& nodes = warehouse.trueMap().nodes();
  ASSERT_EQ(nodes.size(), 59u * 59u);  // thousands of nodes
  std::set<long long> ids;
  int sequential = 0, right_angle = 0;
  std::vector<double> dx, dy;
  for (std::size_t i = 0; i < nodes.size(); ++i) {
    ids.insert(nodes[i].id);
    if (i > 0 && nodes[i].id == nodes[i - 1].id + 1) ++sequential;
    const double off = std::abs(std::remainder(nodes[i].yaw, M_PI / 2));
    if (off < 3 * kDeg) ++right_angle;
    dx.push_back(nodes[i].x - 1.0 - std::round(nodes[i].x - 1.0));
    dy.push_back(nodes[i].y - 1.0 - std::round(nodes[i].y - 1.0));
  }
  EXPECT_EQ(ids.size(), nodes.size());
  EXPECT_LT(sequential, 10);
  const double right_fraction = static_cast<double>(right_angle) / nodes.size();
  EXPECT_GT(right_fraction, 0.8);
  EXPECT_LT(right_fraction, 0.97);  // "mostly", not always
  EXPECT_NEAR(standardDeviation(dx), options.placement_error_m, 0.15 * options.placement_error_m);
  EXPECT_NEAR(standardDeviation(dy), options.placement_error_m, 0.15 * options.placement_error_m);
}

TEST(SimWarehouse, SurveyedMapDiffersByTheConfiguredAmounts) {
  sim::WarehouseOptions options;
  options.length_m = 40;
  options.survey_position_sigma_m = 0.002;
  options.survey_yaw_sigma_rad = 0.2 * kDeg;
  const sim::Warehouse warehouse(options, NodeModel(), 11);
  const auto surveyed = warehouse.surveyedMap();
  std::vector<double> dx, dy, dyaw;
  for (const GroundNode& truth : warehouse.trueMap().nodes()) {
    const GroundNode* s = surveyed.find(truth.id);
    ASSERT_NE(s, nullptr);
    dx.push_back(s->x - truth.x);
    dy.push_back(s->y - truth.y);
    dyaw.push_back(std::remainder(s->yaw - truth.yaw, 2 * M_PI));
  }
  ASSERT_GT(dx.size(), 400u);
  EXPECT_NEAR(standardDeviation(dx), 0.002, 0.0003);
  EXPECT_NEAR(standardDeviation(dy), 0.002, 0.0003);
  EXPECT_NEAR(standardDeviation(dyaw), 0.2 * kDeg, 0.03 * kDeg);
  EXPECT_NEAR(mean(dx), 0.0, 0.0003);
  // Zero error: the surveyed map is the truth.
  options.survey_position_sigma_m = options.survey_yaw_sigma_rad = 0;
  const sim::Warehouse exact(options, NodeModel(), 11);
  const auto same = exact.surveyedMap();
  for (const GroundNode& truth : exact.trueMap().nodes()) {
    EXPECT_EQ(same.find(truth.id)->x, truth.x);
    EXPECT_EQ(same.find(truth.id)->yaw, truth.yaw);
  }
}

TEST(SimWalk, MountLooksBackwardsAndDownFromTheLowerBack) {
  const sim::Pose mount = sim::referenceMount();
  EXPECT_NEAR(cv::determinant(mount.R), 1.0, 1e-12);
  const cv::Vec3d axis = mount.R * cv::Vec3d(0, 0, 1), image_down = mount.R * cv::Vec3d(0, 1, 0);
  EXPECT_LT(axis[0], 0);  // backwards
  EXPECT_NEAR(std::atan2(-axis[2], -axis[0]), 50 * kDeg, 1e-9);
  EXPECT_GT(image_down[0], 0);  // the bottom of the image is the floor nearest the wearer
  EXPECT_NEAR(mount.t[0], -0.06, 1e-12);
}

TEST(SimWalk, EveryScenarioStartsStandingOverANodeInTheImageCentre) {
  auto warehouse = defaultWarehouse();
  const sim::Renderer renderer(warehouse, sim::CameraIntrinsics::referenceDevice());
  for (const std::string& name : sim::scenarioNames()) {
    sim::WalkOptions options;
    options.duration_s = 10;
    const sim::Walk walk(*warehouse, sim::scenarioByName(name), options, 5);
    const sim::Pose first = walk.vestInMap(0.0), later = walk.vestInMap(options.start_stand_s - 0.2);
    EXPECT_LT(cv::norm(first.t - later.t), 0.03) << name;  // standing (sway only)
    EXPECT_EQ(walk.speedAt(1.0), 0.0) << name;
    const sim::Pose camera = walk.cameraInMap(1.0);
    EXPECT_NEAR(camera.t[2], 1.0, 0.05) << name;
    bool found = false;
    for (const sim::NodeInView& view : renderer.nodesInView([&](double) { return camera; })) {
      if (view.id != walk.startNodeId()) continue;
      found = true;
      EXPECT_TRUE(view.whole) << name;
      EXPECT_LT(std::hypot(view.centre[0] - 640, view.centre[1] - 512), 150) << name;
      EXPECT_GT(view.code_px, 18) << name;
    }
    EXPECT_TRUE(found) << name;
  }
}

TEST(SimWalk, TheStartNodeIsReadableInNormalAndLowLight) {
  auto warehouse = defaultWarehouse(2);
  const sim::Renderer renderer(warehouse, sim::CameraIntrinsics::referenceDevice());
  for (const char* name : {"slow", "mixed"}) {
    const sim::Scenario scenario = sim::scenarioByName(name);
    sim::WalkOptions options;
    options.duration_s = 5;
    const sim::Walk walk(*warehouse, scenario, options, 8);
    const double exposure_s = scenario.conditions.exposure_ms * 1e-3;
    int decoded = 0;
    for (int k = 0; k < 3; ++k) {
      const double start = 0.4 + 0.5 * k;
      const sim::RenderedFrame frame =
          renderer.render([&](double f) { return walk.cameraInMap(start + f * exposure_s); }, scenario.conditions, k);
      for (const sim::NodeInView& view : frame.nodes)
        if (view.id == walk.startNodeId() && view.whole)
          decoded += sim::decodeNodeRegion(frame.image, view, warehouse->model(), 500).decoded ? 1 : 0;
    }
    EXPECT_GE(decoded, 2) << name << ": the start node must be readable";
  }
}

TEST(SimWalk, ScenariosMoveAsNamed) {
  auto warehouse = defaultWarehouse();
  const auto profile = [&](const std::string& name, std::uint64_t seed) {
    sim::WalkOptions options;
    options.duration_s = 40;
    return std::make_unique<sim::Walk>(*warehouse, sim::scenarioByName(name), options, seed);
  };
  const auto maxSpeed = [](const sim::Walk& walk) {
    double v = 0;
    for (double t = 0; t < walk.duration(); t += 0.05) v = std::max(v, walk.speedAt(t));
    return v;
  };
  EXPECT_LT(maxSpeed(*profile("slow", 1)), 0.95);
  const double fast = maxSpeed(*profile("fast", 1));
  EXPECT_GT(fast, 1.5);
  EXPECT_LE(fast, 2.0 + 1e-9);
  // Backward: the vest faces away from its motion while walking backwards.
  {
    auto walk = profile("backward", 2);
    int backward = 0, total = 0;
    for (double t = 3; t < walk->duration() - 1; t += 0.1) {
      if (walk->activityAt(t) != sim::Activity::kWalkBackward || walk->speedAt(t) < 0.3) continue;
      const sim::Pose a = walk->vestInMap(t - 0.25), b = walk->vestInMap(t + 0.25);
      const cv::Vec3d motion = b.t - a.t, facing = a.R * cv::Vec3d(1, 0, 0);
      ++total;
      backward += motion.dot(facing) < 0 ? 1 : 0;
    }
    ASSERT_GT(total, 50);
    EXPECT_GT(static_cast<double>(backward) / total, 0.9);
  }
  // Crouching lowers the vest and pitches the torso forwards (the camera then looks further).
  {
    auto walk = profile("crouch", 3);
    double lowest = 10;
    for (double t = 0; t < walk->duration(); t += 0.05) lowest = std::min(lowest, walk->vestInMap(t).t[2]);
    EXPECT_LT(lowest, 0.7);
    EXPECT_GT(lowest, 0.5);
  }
  // Standing stays near the start.
  {
    auto walk = profile("standing", 4);
    double farthest = 0;
    for (double t = 0; t < walk->duration(); t += 0.1)
      farthest = std::max(farthest, cv::norm(walk->vestInMap(t).t - walk->vestInMap(0).t));
    EXPECT_LT(farthest, 3.0);
  }
}

TEST(SimWalk, GaitBobsSwaysAndNeverEntersARack) {
  auto warehouse = defaultWarehouse();
  sim::WalkOptions options;
  options.duration_s = 60;
  const sim::Walk walk(*warehouse, sim::scenarioByName("fast"), options, 6);
  std::vector<double> heights, rolls;
  for (double t = 5; t < 60; t += 0.01) {
    const sim::Pose p = walk.vestInMap(t);
    for (const sim::FloorRect& rack : warehouse->racks()) ASSERT_FALSE(rack.contains(p.t[0], p.t[1])) << "t " << t;
    if (walk.activityAt(t) != sim::Activity::kWalk || walk.speedAt(t) < 1.4) continue;
    heights.push_back(p.t[2]);
    rolls.push_back(std::atan2(p.R(2, 1), p.R(2, 2)));
  }
  ASSERT_GT(heights.size(), 1000u);
  EXPECT_GT(standardDeviation(heights), 0.01);   // bob of a few centimetres
  EXPECT_LT(standardDeviation(heights), 0.04);
  EXPECT_GT(standardDeviation(rolls), 1.0 * kDeg);
  EXPECT_LT(standardDeviation(rolls), 6.0 * kDeg);
}

TEST(SimOdometry, DriftsByTheConfiguredAmountAndNoMore) {
  auto warehouse = defaultWarehouse();
  sim::OdometryOptions options;  // 2 % scale, 0.3 deg / sqrt(s), 0.003 rad of roll and pitch
  std::vector<double> heading_increments, tilt_errors;
  for (std::uint64_t seed = 1; seed <= 24; ++seed) {
    sim::WalkOptions walk_options;
    walk_options.duration_s = 50;
    const sim::Walk walk(*warehouse, sim::scenarioByName("slow"), walk_options, seed);
    double scale = 0;
    const auto vo = sim::simulateOdometry(walk, options, seed, &scale);
    ASSERT_NEAR(std::abs(scale - 1), 0.02, 1e-12);
    double travelled_vo = 0, travelled_truth = 0;
    double previous_error = 0;
    for (std::size_t k = 1; k < vo.size(); ++k) {
      travelled_vo += cv::norm(vo[k].odom_to_vest.t - vo[k - 1].odom_to_vest.t);
      travelled_truth += cv::norm(walk.vestInMap(vo[k].t_s).t - walk.vestInMap(vo[k - 1].t_s).t);
      if (k % 30 == 0) {  // heading error, once a second
        const double truth_yaw = std::remainder(walk.vestInMap(vo[k].t_s).yaw() - walk.vestInMap(0).yaw(), 2 * M_PI);
        const double error = std::remainder(vo[k].odom_to_vest.yaw() - truth_yaw, 2 * M_PI);
        heading_increments.push_back(error - previous_error);
        previous_error = error;
        // The gravity estimate's error: the vertical as the odometry and the truth see it in the vest.
        const cv::Vec3d up_vo = vo[k].odom_to_vest.R.t() * cv::Vec3d(0, 0, 1);
        const cv::Vec3d up_truth = walk.vestInMap(vo[k].t_s).R.t() * cv::Vec3d(0, 0, 1);
        tilt_errors.push_back(std::acos(std::min(1.0, up_vo.dot(up_truth))));
      }
    }
    ASSERT_GT(travelled_truth, 10.0);
    EXPECT_NEAR(travelled_vo / travelled_truth, scale, 0.001) << "seed " << seed;
  }
  EXPECT_NEAR(standardDeviation(heading_increments), 0.3 * kDeg, 0.03 * kDeg);
  EXPECT_NEAR(mean(heading_increments), 0.0, 0.03 * kDeg);
  // Roll and pitch each off by tilt_error_sigma_rad: the tilt's RMS is sqrt(2) times it.
  double tilt_square = 0;
  for (double e : tilt_errors) tilt_square += e * e / tilt_errors.size();
  EXPECT_NEAR(std::sqrt(tilt_square), std::sqrt(2.0) * options.tilt_error_sigma_rad,
              0.2 * std::sqrt(2.0) * options.tilt_error_sigma_rad);
  // Zero drift: odometry is the true motion.
  sim::WalkOptions walk_options;
  walk_options.duration_s = 20;
  const sim::Walk walk(*warehouse, sim::scenarioByName("fast"), walk_options, 3);
  const auto exact = sim::simulateOdometry(walk, {30.0, 0.0, 0.0, 0.0}, 3);
  const sim::Pose map_to_odom = walk.vestInMap(0) * exact.front().odom_to_vest.inverse();
  for (const auto& s : exact) {
    const sim::Pose truth = walk.vestInMap(s.t_s);
    EXPECT_LT(cv::norm((map_to_odom * s.odom_to_vest).t - truth.t), 1e-6);
    EXPECT_LT(cv::norm(cv::Mat((map_to_odom * s.odom_to_vest).R - truth.R)), 1e-6);
  }
  EXPECT_NEAR(exact[1].t_s - exact[0].t_s, 1.0 / 30, 1e-12);
}

// simulate --plant-misreads 2 --plant-offset DX,DY and --plant-start (the fault-injection walks of
// test/faults/): the planted stickers follow each other and both name the node at the same offset
// (one consistent wrong relocation); the start node names a node far away; no random draw changes
// the offset choice; an offset with no node there is refused.
TEST(SimPlant, OffsetStickersAgreeOnOneRelocationAndTheStartNamesAFarNode) {
  auto warehouse = defaultWarehouse(5);
  const sim::Renderer renderer(warehouse, sim::CameraIntrinsics::referenceDevice());
  const sim::Scenario scenario = sim::scenarioByName("slow");
  sim::WalkOptions options;
  options.duration_s = 40;
  const sim::Walk walk(*warehouse, scenario, options, 5);
  const double exposure_s = scenario.conditions.exposure_ms * 1e-3, rate_hz = 15;
  std::vector<double> starts;
  for (int k = 0; k < static_cast<int>((options.duration_s - exposure_s) * rate_hz) + 1; ++k) starts.push_back(k / rate_hz);
  sim::PlantOptions plant;
  plant.count = 2;
  const double dx = 2.4, dy = 0.0;
  const std::vector<sim::PlantedMisread> planted =
      sim::choosePlantedOffset(renderer, walk, starts, exposure_s, plant, dx, dy);
  ASSERT_EQ(planted.size(), 2u);
  const auto& map = warehouse->trueMap();
  std::set<long long> ids;
  for (const sim::PlantedMisread& m : planted) {
    const GroundNode* real = map.find(m.true_id);
    const GroundNode* shown = map.find(m.shown_id);
    ASSERT_NE(real, nullptr);
    ASSERT_NE(shown, nullptr);
    EXPECT_NEAR(shown->x - real->x, dx, 0.3) << m.true_id;  // grid pitch 1.2 m, placement error 1.5 cm
    EXPECT_NEAR(shown->y - real->y, dy, 0.3) << m.true_id;
    EXPECT_GE(m.first_whole_s, plant.skip_first_s);
    EXPECT_GE(m.whole_frames, plant.min_whole_frames);
    ids.insert(m.true_id);
    ids.insert(m.shown_id);
  }
  EXPECT_EQ(ids.size(), 4u) << "a planted node is shown, or one id shown twice";
  EXPECT_LT(planted[0].first_whole_s, planted[1].first_whole_s);
  EXPECT_GT(planted[0].first_whole_s, 0.2 * options.duration_s) << "from a third of the candidates on";
  const std::vector<sim::PlantedMisread> again =
      sim::choosePlantedOffset(renderer, walk, starts, exposure_s, plant, dx, dy);
  ASSERT_EQ(again.size(), 2u);
  EXPECT_EQ(again[0].true_id, planted[0].true_id);
  EXPECT_EQ(again[1].shown_id, planted[1].shown_id);
  // Half a grid pitch diagonally: no node within 0.3 m of that point anywhere.
  EXPECT_THROW(sim::choosePlantedOffset(renderer, walk, starts, exposure_s, plant, 0.6, 0.6), std::runtime_error);

  const sim::PlantedMisread start = sim::choosePlantedStart(renderer, walk, starts, exposure_s, plant, {}, 5);
  EXPECT_EQ(start.true_id, walk.startNodeId());
  EXPECT_LT(start.first_whole_s, 0.5);
  const GroundNode* real = map.find(start.true_id);
  const GroundNode* shown = map.find(start.shown_id);
  ASSERT_NE(shown, nullptr);
  EXPECT_GE(std::hypot(shown->x - real->x, shown->y - real->y), plant.min_distance_m);
  const std::vector<long long> excluded = {start.shown_id};
  EXPECT_NE(sim::choosePlantedStart(renderer, walk, starts, exposure_s, plant, excluded, 5).shown_id, start.shown_id);
}
