// simulate --occluders: shoes and pallets over the floor. The cells the truth calls hidden are
// covered in the rendered image and the ones it calls visible are not; without occluders every
// render is the plain one; a walk hides a few cells of some nodes, not all of every node.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <memory>
#include <utility>
#include <vector>

#include <opencv2/imgproc.hpp>

#include "ground_node_localization/sim/still.h"
#include "ground_node_localization/sim/walker.h"

namespace sim = ground_node_localization::sim;
using ground_node_localization::GroundNode;
using ground_node_localization::NodeModel;

namespace {

constexpr double kDeg = M_PI / 180.0;
constexpr double kRateHz = 15.0;

int popcount(unsigned mask) { return __builtin_popcount(mask); }

// The code of cell `cell` of `node` in raw pixels, as seen from `camera_in_map`.
std::vector<cv::Point2f> codeQuad(const sim::Renderer& renderer, const sim::Pose& camera_in_map, const GroundNode& node,
                                  int cell) {
  const NodeModel& model = renderer.warehouse().model();
  const sim::Pose node_in_camera =
      camera_in_map.inverse() * sim::Pose::fromXyzRpy(node.x, node.y, 0.0, 0.0, 0.0, node.yaw);
  const auto c = model.cellCentre(cell);
  const double cs = 0.5 * model.cell_size;
  const double corners[4][2] = {{-cs, -cs}, {cs, -cs}, {cs, cs}, {-cs, cs}};
  std::vector<cv::Point2f> quad;
  for (const auto& k : corners) {
    cv::Vec2d px;
    renderer.optics().project(node_in_camera.apply({c[0] + k[0], c[1] + k[1], 0.0}), &px);
    quad.emplace_back(static_cast<float>(px[0]), static_cast<float>(px[1]));
  }
  return quad;
}

// Largest |a - b| over the quad grown (grow_px > 0) or shrunk (< 0); -1 when nothing is left.
int maxDifference(const cv::Mat& a, const cv::Mat& b, const std::vector<cv::Point2f>& quad, int grow_px) {
  cv::Mat mask(a.size(), CV_8U, cv::Scalar(0));
  std::vector<cv::Point> points;
  for (const cv::Point2f& p : quad) points.emplace_back(cvRound(p.x * 16), cvRound(p.y * 16));
  cv::fillConvexPoly(mask, points, cv::Scalar(255), cv::LINE_8, 4);
  if (grow_px != 0) {
    const int r = std::abs(grow_px);
    const cv::Mat kernel = cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * r + 1, 2 * r + 1));
    if (grow_px > 0) cv::dilate(mask, mask, kernel);
    else cv::erode(mask, mask, kernel);
  }
  if (cv::countNonZero(mask) == 0) return -1;
  cv::Mat difference;
  cv::absdiff(a, b, difference);
  double max_value = 0;
  cv::minMaxLoc(difference, nullptr, &max_value, nullptr, nullptr, mask);
  return static_cast<int>(max_value);
}

struct CellCheck {
  int hidden = 0, hidden_shown_covered = 0;
  int visible = 0, visible_unchanged = 0;
};

// Renders the frame with and without `occluders` (noiseless) and checks every in-view cell of
// every node in view: a hidden cell's code area changes, a visible cell's (shrunk by the motion
// blur plus the lens blur) does not.
void checkCells(const sim::Renderer& renderer, const sim::ExposurePath& path, const sim::ImagingConditions& conditions,
                const std::vector<sim::FloorOccluder>& occluders, CellCheck* check) {
  const cv::Mat plain = renderer.render(path, conditions, 7).image;
  const cv::Mat covered = renderer.render(path, conditions, 7, occluders).image;
  const sim::Pose mid = path(0.5);
  std::vector<sim::NodeInView> views = renderer.nodesInView(path);
  for (const sim::NodeCells& cells : renderer.cellsInView(path, occluders)) {
    const GroundNode* node = renderer.warehouse().trueMap().find(cells.id);
    ASSERT_NE(node, nullptr);
    double blur_px = 0;
    for (const sim::NodeInView& v : views)
      if (v.id == cells.id) blur_px = v.blur_px;
    for (int cell = 0; cell < 9; ++cell) {
      if (!(cells.in_view_mask >> cell & 1)) continue;
      const std::vector<cv::Point2f> quad = codeQuad(renderer, mid, *node, cell);
      if (cells.visible_mask >> cell & 1) {
        const int inner = maxDifference(plain, covered, quad, -(2 + static_cast<int>(std::ceil(blur_px))));
        if (inner < 0) continue;  // too blurred to tell
        ++check->visible;
        check->visible_unchanged += inner <= 1;
      } else {
        ++check->hidden;
        check->hidden_shown_covered += maxDifference(plain, covered, quad, 1) >= 4;
      }
    }
  }
}

std::shared_ptr<sim::Warehouse> defaultWarehouse(std::uint64_t seed) {
  return std::make_shared<sim::Warehouse>(sim::WarehouseOptions(), NodeModel(), seed);
}

}  // namespace

TEST(SimOccluders, WithoutOccludersTheRenderIsThePlainOne) {
  const auto warehouse = defaultWarehouse(2);
  const sim::Walk walk(*warehouse, sim::scenarioByName("fast"), sim::WalkOptions(), 2);
  const sim::Renderer renderer(warehouse, sim::CameraIntrinsics::referenceDevice());
  const sim::ImagingConditions conditions = sim::scenarioByName("fast").conditions;
  const double exposure_s = conditions.exposure_ms * 1e-3;
  // Occluders far from the view paint nothing either.
  sim::FloorOccluder far;
  far.x = -50, far.y = -50, far.half_length_m = far.half_width_m = 0.5;
  for (double start : {1.0, 6.4}) {
    const sim::ExposurePath path = [&](double f) { return walk.cameraInMap(start + f * exposure_s); };
    const cv::Mat unset = renderer.render(path, conditions, 5).image;
    const cv::Mat none = renderer.render(path, conditions, 5, {}).image;
    const cv::Mat away = renderer.render(path, conditions, 5, {far}).image;
    EXPECT_EQ(cv::countNonZero(unset != none), 0) << "t = " << start;
    EXPECT_EQ(cv::countNonZero(unset != away), 0) << "t = " << start;
    // cellsInView without occluders: every cell in view is visible.
    for (const sim::NodeCells& cells : renderer.cellsInView(path, {}))
      EXPECT_EQ(cells.in_view_mask, cells.visible_mask);
  }
  // Deterministic from the seed.
  const auto a = sim::palletOccluders(*warehouse), b = sim::palletOccluders(*defaultWarehouse(2));
  ASSERT_EQ(a.size(), b.size());
  ASSERT_FALSE(a.empty());
  for (std::size_t i = 0; i < a.size(); ++i) EXPECT_EQ(a[i].x, b[i].x);
  EXPECT_NE(sim::palletOccluders(*defaultWarehouse(3)).front().x, a.front().x);
}

TEST(SimOccluders, ShoeAndPalletOverAStillNode) {
  // A sharp, noiseless view of one node; a pallet corner and a shoe's toe over parts of it, at
  // offsets drawn over a few placements: hidden cells are covered in the image, visible ones untouched.
  const sim::CameraIntrinsics optics = sim::CameraIntrinsics::referenceDevice();
  const GroundNode node{4242, 0.0, 0.0, 20 * kDeg};
  sim::FloorStyle floor;
  floor.sticker_wear = false;
  const auto warehouse = std::make_shared<sim::Warehouse>(std::vector<GroundNode>{node}, NodeModel(), 9);
  const sim::Renderer renderer(warehouse, optics, floor);
  sim::ImagingConditions conditions;
  conditions.noise = false;
  const sim::Pose camera = sim::cameraLookingAt({-0.8, 0.1, 1.0}, {0.0, 0.0, 0.0}, 3 * kDeg);
  const sim::ExposurePath path = [&](double) { return camera; };
  CellCheck check;
  int partly = 0;
  for (int placement = 0; placement < 6; ++placement) {
    const double e = -0.03 + 0.013 * placement;  // from most of the node under the pallet to none
    sim::FloorOccluder pallet;
    pallet.half_length_m = 0.6, pallet.half_width_m = 0.4, pallet.boards = true, pallet.albedo = 0.25;
    pallet.yaw = 0.3 * placement;
    const double c = std::cos(pallet.yaw), s = std::sin(pallet.yaw);
    pallet.x = c * (e + 0.6) - s * (0.5 * e + 0.4);
    pallet.y = s * (e + 0.6) + c * (0.5 * e + 0.4);
    sim::FloorOccluder shoe;
    shoe.kind = sim::FloorOccluder::Kind::kShoe;
    shoe.corner_radius_m = 0.05, shoe.half_length_m = 0.09, shoe.albedo = 0.08;
    shoe.yaw = M_PI + 0.5 * placement;
    shoe.x = -0.02 * placement - 0.14 * std::cos(shoe.yaw) - 0.02, shoe.y = -0.14 * std::sin(shoe.yaw) - 0.03;
    const std::vector<sim::FloorOccluder> occluders{pallet, shoe};
    const std::vector<sim::NodeCells> cells = renderer.cellsInView(path, occluders);
    ASSERT_EQ(cells.size(), 1u);
    EXPECT_EQ(cells[0].in_view_mask, 511);
    const int hidden = 9 - popcount(cells[0].visible_mask);
    partly += hidden > 0 && hidden < 9;
    checkCells(renderer, path, conditions, occluders, &check);
  }
  std::printf("still: %d/%d hidden cells covered, %d/%d visible unchanged\n", check.hidden_shown_covered, check.hidden,
              check.visible_unchanged, check.visible);
  EXPECT_GE(partly, 3);
  EXPECT_GT(check.hidden, 5);
  EXPECT_GT(check.visible, 5);
  EXPECT_EQ(check.hidden_shown_covered, check.hidden);
  EXPECT_EQ(check.visible_unchanged, check.visible);
}

TEST(SimOccluders, AFastWalkHidesAFewCellsOfSomeNodes) {
  // simulate --scenario fast --seed 2 --duration 20 --occluders: pallets and the wearer's shoes.
  const std::uint64_t seed = 2;
  const auto warehouse = defaultWarehouse(seed);
  const sim::Scenario scenario = sim::scenarioByName("fast");
  sim::WalkOptions options;
  options.duration_s = 20;
  const sim::Walk walk(*warehouse, scenario, options, seed);
  const sim::Renderer renderer(warehouse, sim::CameraIntrinsics::referenceDevice());
  const std::vector<sim::FloorOccluder> pallets = sim::palletOccluders(*warehouse, walk.startNodeId());
  const double exposure_s = scenario.conditions.exposure_ms * 1e-3;
  const int frames = static_cast<int>(std::floor((options.duration_s - exposure_s) * kRateHz)) + 1;
  int rows = 0, partly_hidden = 0, untouched = 0, wholly_hidden = 0, shoe_frames = 0;
  std::vector<std::pair<double, int>> partial_frames;  // (blur, frame) with a node partly hidden
  const sim::CameraIntrinsics& optics = renderer.optics();
  for (int k = 0; k < frames; ++k) {
    const double start = k / kRateHz, mid = start + 0.5 * exposure_s;
    const sim::ExposurePath path = [&](double f) { return walk.cameraInMap(start + f * exposure_s); };
    std::vector<sim::FloorOccluder> occluders = pallets;
    bool shoe_in_view = false;
    for (const sim::FloorOccluder& shoe : walk.feetAt(mid)) {
      occluders.push_back(shoe);
      cv::Vec2d px;
      const sim::Pose map_in_camera = path(0.5).inverse();
      for (double along : {-shoe.half_length_m - shoe.corner_radius_m, 0.0}) {
        const cv::Vec3d p(shoe.x + along * std::cos(shoe.yaw), shoe.y + along * std::sin(shoe.yaw), 0.0);
        shoe_in_view |= optics.project(map_in_camera.apply(p), &px) && px[0] >= 0 && px[1] >= 0 &&
                        px[0] < optics.width && px[1] < optics.height;
      }
    }
    shoe_frames += shoe_in_view;
    double partial_blur_px = -1;
    const std::vector<sim::NodeInView> views = renderer.nodesInView(path);
    for (const sim::NodeCells& cells : renderer.cellsInView(path, occluders)) {
      if (popcount(cells.in_view_mask) < 9) continue;  // border-cut nodes: not the occluders' doing
      ++rows;
      const int hidden = 9 - popcount(cells.visible_mask);
      partly_hidden += hidden > 0 && hidden < 9;
      wholly_hidden += hidden == 9;
      untouched += hidden == 0;
      if (hidden > 0 && hidden < 9)
        for (const sim::NodeInView& v : views)
          if (v.id == cells.id) partial_blur_px = std::max(partial_blur_px, v.blur_px);
    }
    if (partial_blur_px >= 0) partial_frames.emplace_back(partial_blur_px, k);
  }
  // The sharpest of them (a visible cell is checked inside the margin its blur leaves).
  std::sort(partial_frames.begin(), partial_frames.end());
  std::vector<int> to_render;
  for (const auto& candidate : partial_frames) {
    bool near = false;
    for (int k : to_render) near |= std::abs(k - candidate.second) < 10;
    if (!near && to_render.size() < 4) to_render.push_back(candidate.second);
  }
  ASSERT_GT(rows, 100);
  EXPECT_GT(partly_hidden, 10) << rows << " whole-in-view node rows";
  EXPECT_GT(untouched, partly_hidden + wholly_hidden);  // most nodes stay clear
  EXPECT_GT(shoe_frames, 0);                            // the shoes show now and then
  EXPECT_LT(shoe_frames, frames / 2);                   // not all the time
  // Pixels: a few of those frames rendered noiseless with and without the occluders.
  sim::ImagingConditions conditions = scenario.conditions;
  conditions.noise = false;
  CellCheck check;
  for (int k : to_render) {
    const double start = k / kRateHz;
    const sim::ExposurePath path = [&](double f) { return walk.cameraInMap(start + f * exposure_s); };
    std::vector<sim::FloorOccluder> occluders = pallets;
    for (const sim::FloorOccluder& shoe : walk.feetAt(start + 0.5 * exposure_s)) occluders.push_back(shoe);
    checkCells(renderer, path, conditions, occluders, &check);
  }
  std::printf("fast seed 2, 20 s: %d node rows wholly in view: %d untouched, %d partly hidden, %d wholly hidden; shoes "
              "in view in %d of %d frames; pixels of %zu frames: %d/%d hidden cells covered, %d/%d visible unchanged\n",
              rows, untouched, partly_hidden, wholly_hidden, shoe_frames, frames, to_render.size(),
              check.hidden_shown_covered, check.hidden, check.visible_unchanged, check.visible);
  EXPECT_GT(check.hidden, 0);
  EXPECT_GT(check.visible, 10) << to_render.size() << " frames rendered";
  EXPECT_EQ(check.hidden_shown_covered, check.hidden);
  EXPECT_EQ(check.visible_unchanged, check.visible);
}
