// The core pipeline on the simulator's stills (rendered at test time): pose accuracy, grid and
// orientation through a full turn, the four candidates, orientation from code and corner,
// misread payloads refused, the decode budget, frames without a node.
#include <algorithm>
#include <array>
#include <chrono>
#include <limits>
#include <memory>
#include <cmath>
#include <cstdio>
#include <string>
#include <random>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "ground_node_localization/exposure_estimator.h"
#include "ground_node_localization/grid_finder.h"
#include "ground_node_localization/node_detector.h"
#include "ground_node_localization/node_tracker.h"
#include "ground_node_localization/pipeline.h"
#include "ground_node_localization/sim/renderer.h"
#include "ground_node_localization/sim/still.h"
#include "ground_node_localization/sim/walker.h"
#include "ground_node_localization/sim/warehouse.h"
#include "ground_node_localization/wearer_pose.h"

#include "still_test_support.h"
#include "walk_test_support.h"

using namespace ground_node_localization;
using namespace ground_node_localization::still_test;
namespace sim = ground_node_localization::sim;

namespace {

// Index of the candidate nearest the truth (position).
int nearestCandidate(const PoseResult& pose, const sim::Pose& truth, double* error_m) {
  int best = -1;
  double best_error = 1e9;
  for (int k = 0; k < static_cast<int>(pose.camera_in_node.size()); ++k) {
    const double e = cv::norm(pose.camera_in_node[k].translation - truth.t);
    if (e < best_error) best_error = e, best = k;
  }
  if (error_m) *error_m = best_error;
  return best;
}

// Verification's input as the tracker gives it: the cells at `cells_px` (the node's cell order), the
// centre's sigma and the search radius in cell pitches, the window the cells' box grown by
// `grow_pitches`, five cells needed.
GridPrediction predictionAt(const std::array<cv::Point2d, 9>& cells_px, double code_px, double pitch_px,
                            double sigma_pitches, double radius_pitches, double grow_pitches) {
  GridPrediction prediction;
  for (int k = 0; k < 9; ++k) prediction.cells_px[k] = cv::Point2f(cells_px[k]);
  prediction.code_px = code_px;
  prediction.search_radius_px = radius_pitches * pitch_px;
  prediction.centre_sigma_px = sigma_pitches * pitch_px;
  prediction.min_cells = 5;
  const std::vector<cv::Point2f> cells(prediction.cells_px.begin(), prediction.cells_px.end());
  const cv::Rect box = cv::boundingRect(cells);
  const int grow = static_cast<int>(grow_pitches * pitch_px);
  prediction.window = cv::Rect(box.x - grow, box.y - grow, box.width + 2 * grow, box.height + 2 * grow);
  return prediction;
}

// The camera moving at `speed_m_s` along `heading_rad` in the floor plane over the still's exposure (a smear).
void walkAt(sim::StillRequest* request, double speed_m_s, double heading_rad) {
  request->linear_velocity = {speed_m_s * std::cos(heading_rad), speed_m_s * std::sin(heading_rad), 0.0};
}

// The largest distance of a labelled grid's found cells from their true centres (raw pixels).
double worstFoundCellPx(const NodeGrid& grid, const std::array<cv::Point2d, 9>& truth) {
  double worst = 0;
  for (int k = 0; k < 9; ++k)
    if (grid.cell_found[k]) worst = std::max(worst, cv::norm(cv::Point2d(grid.lattice_px[k]) - truth[k]));
  return worst;
}

// The node's travel in the image over the still's exposure (raw pixels): the blur vector as the
// tracker predicts it from the odometry's motion.
cv::Vec2d travelOverExposure(const sim::StillRequest& request, const sim::Still& still, const CameraModel& camera) {
  const Pose mid = sim::toCorePose(still.truth.camera_in_node);
  auto nodeAt = [&](double sign) {
    Pose camera_then = mid;
    camera_then.translation += sign * 0.5 * request.conditions.exposure_ms * 1e-3 * request.linear_velocity;
    return camera.project({cv::Point3d(0, 0, 0)}, camera_then.inverse()).front();
  };
  const cv::Point2d travel = nodeAt(1.0) - nodeAt(-1.0);
  return cv::Vec2d(travel.x, travel.y);
}

// A still cut by one image border (`side`: left, top, right, bottom) between the node's outer and middle
// rows: at `fraction` of the way from the outer row's centres to the middle row's (negative: outside the
// outer row). The cells' true centres in the cut image, the pitch, the direction into the image.
struct CutView {
  cv::Mat image;
  std::array<cv::Point2d, 9> cells;
  double pitch = 0.0;
  cv::Point2d inwards;
  bool along_x = false;  // the cut runs along y (left or right border)
};

CutView cutAt(const sim::Still& still, int side, double fraction) {
  CutView view;
  view.along_x = side % 2 == 0;
  const double sign = side < 2 ? 1.0 : -1.0;  // towards the image's inside
  std::vector<double> across;
  for (const auto& c : still.truth.cell_centres) across.push_back(sign * (view.along_x ? c[0] : c[1]));
  std::sort(across.begin(), across.end());
  const double cut = sign * (across[2] + fraction * (across[3] - across[2]));
  cv::Rect crop(0, 0, still.image.cols, still.image.rows);
  if (side == 0) crop.x = static_cast<int>(std::ceil(cut)), crop.width -= crop.x;
  if (side == 1) crop.y = static_cast<int>(std::ceil(cut)), crop.height -= crop.y;
  if (side == 2) crop.width = static_cast<int>(std::floor(cut));
  if (side == 3) crop.height = static_cast<int>(std::floor(cut));
  view.image = still.image(crop).clone();
  for (int k = 0; k < 9; ++k)
    view.cells[k] = cv::Point2d(still.truth.cell_centres[k][0] - crop.x, still.truth.cell_centres[k][1] - crop.y);
  view.pitch = 0.5 * cv::norm(view.cells[2] - view.cells[0]);
  view.inwards = view.along_x ? cv::Point2d(sign, 0) : cv::Point2d(0, sign);
  return view;
}

// `image` with a pallet's board over it: the band from `edge` to `far` cell pitches past `centre` along
// `v`, `half_width` pitches either side along `u` (`u`, `v`: one pitch each), grey `grey` plus `grain`,
// smeared along `travel` (raw pixels; a zero travel leaves the board sharp) as the sticker under it is.
cv::Mat withBoard(const cv::Mat& image, const cv::Point2d& centre, const cv::Point2d& u, const cv::Point2d& v,
                  double edge, double far, double half_width, double grey, std::normal_distribution<double>& grain,
                  std::mt19937& rng, const cv::Vec2d& travel = cv::Vec2d(0, 0)) {
  std::vector<cv::Point> board;
  for (const auto& [a, b] : {std::pair{-half_width, edge}, {half_width, edge}, {half_width, far}, {-half_width, far}}) {
    const cv::Point2d p = centre + a * u + b * v;
    board.emplace_back(cvRound(p.x), cvRound(p.y));
  }
  cv::Mat cover(image.size(), CV_32F, cv::Scalar(0));
  cv::fillConvexPoly(cover, board, cv::Scalar(1.0));
  if (cv::norm(travel) > 0) {
    const int half = static_cast<int>(std::ceil(0.5 * cv::norm(travel))) + 1;
    cv::Mat kernel(2 * half + 1, 2 * half + 1, CV_32F, cv::Scalar(0));
    for (int s = 0; s <= 4 * half; ++s) {
      const double f = -0.5 + double(s) / (4 * half);
      kernel.at<float>(cvRound(half + f * travel[1]), cvRound(half + f * travel[0])) += 1.0f;
    }
    kernel /= cv::sum(kernel)[0];
    cv::filter2D(cover, cover, CV_32F, kernel);
  }
  cv::Mat out = image.clone();
  for (int y = 0; y < out.rows; ++y)
    for (int x = 0; x < out.cols; ++x) {
      const float a = cover.at<float>(y, x);
      if (a > 0)
        out.at<unsigned char>(y, x) =
            cv::saturate_cast<unsigned char>((1 - a) * out.at<unsigned char>(y, x) + a * (grey + grain(rng)));
    }
  return out;
}

}  // namespace

TEST(Pipeline, PoseErrorOnSharpViewsAt1To1_5m) {
  std::vector<double> errors;
  int views = 0, fixes = 0;
  for (double distance : {1.0, 1.25, 1.5}) {
    for (int i = 0; i < 6; ++i) {
      const sim::StillRequest request = viewRequest(distance, (i * 60 + 17) * kDeg, 100 + views);
      const sim::Still still = sim::renderStill(request);
      ASSERT_TRUE(still.truth.whole);
      ++views;
      Pipeline pipeline(mapWith(request), cameraOf(still.calibrated), PipelineParams());
      const PipelineResult r = pipeline.process(still.image);
      if (!r.fix) {
        ADD_FAILURE() << "no fix at " << distance << " m, view " << i << ": " << reasonName(r.reason) << " " << r.detail;
        continue;
      }
      ++fixes;
      double error = 0;
      nearestCandidate(r.pose, still.truth.camera_in_node, &error);
      errors.push_back(error);
      // Calibration off by 0.3 % focal and 1.5 px principal point: a few mm at 1.5 m, plus noise.
      EXPECT_LT(error, 0.03) << "at " << distance << " m, view " << i;
      EXPECT_LT(r.pose.reprojection_error_px, 1.0);
    }
  }
  EXPECT_EQ(fixes, views);
  std::sort(errors.begin(), errors.end());
  ASSERT_FALSE(errors.empty());
  EXPECT_LT(errors[errors.size() / 2], 0.012) << "median position error";
}

// A node seen at a slant of about 1/4 (the camera 15 deg above the floor, 1.5 m away, as a crouching
// wearer sees a far node: 16-17 px codes squashed to 4-5 px vertically), in a region of interest
// around its sticker. A grid counts when each rendered cell centre has a found one within 1.5 px (the
// search's lattice is unlabelled). Measured: upright 0 of 8 (one wrong lattice), stretched 6 of 8
// (the other two: the upright's wrong lattice, and one 7 px off), 0.4 - 1.3 px.
TEST(GridFinder, SlantedNodesAreFoundInTheStretchedRegion) {
  int views = 0, upright_good = 0, stretched_good = 0;
  GridFinderParams upright_params;
  upright_params.oblique_stretch = 1.0;
  const NodeModel model;
  GridFinderParams stretched_params;
  stretched_params.oblique_stretch = 2.5;
  const GridFinder upright(model, upright_params), stretched(model, stretched_params);
  auto worstCellError = [](const NodeGrid& grid, const sim::StillTruth& truth) {
    if (!grid.found) return 1e9;
    double worst = 0;
    for (const auto& t : truth.cell_centres) {
      double nearest = 1e9;
      for (const auto& p : grid.lattice_px) nearest = std::min(nearest, cv::norm(cv::Vec2d(p.x, p.y) - t));
      worst = std::max(worst, nearest);
    }
    return worst;
  };
  for (int i = 0; i < 8; ++i) {
    const sim::StillRequest request = viewRequest(1.5, (i * 45 + 10) * kDeg, 2100 + i, 15.0);
    const sim::Still still = sim::renderStill(request);
    ASSERT_TRUE(still.truth.whole);
    ++views;
    std::vector<cv::Point2f> corners;
    for (const auto& c : still.truth.sticker_corners) corners.emplace_back(c[0], c[1]);
    NodeRoi roi;
    const cv::Rect box = cv::boundingRect(corners);
    roi.rect = cv::Rect(box.x - box.width / 4, box.y - box.height / 4, box.width * 3 / 2, box.height * 3 / 2) &
               cv::Rect(0, 0, still.image.cols, still.image.rows);
    roi.centre = 0.25f * (corners[0] + corners[1] + corners[2] + corners[3]);
    roi.sticker_px = static_cast<float>(std::sqrt(cv::contourArea(corners)));
    const CameraModel camera = cameraOf(still.calibrated);
    const double upright_error = worstCellError(upright.find(still.image, roi, camera), still.truth);
    const double stretched_error = worstCellError(stretched.find(still.image, roi, camera), still.truth);
    upright_good += upright_error < 1.5;
    stretched_good += stretched_error < 1.5;
    auto text = [](double error_px) {
      char out[32];
      std::snprintf(out, sizeof(out), error_px < 1e8 ? "%.2f px" : "(no grid)", error_px);
      return std::string(out);
    };
    std::printf("slanted view %d (code %.1f px): worst cell error upright %s, stretched %s\n", i, still.truth.code_px,
                text(upright_error).c_str(), text(stretched_error).c_str());
  }
  EXPECT_GE(stretched_good, views - 2) << "the stretched search";
  EXPECT_LE(upright_good, 2) << "the upright search alone: if it finds these, the test no longer tests";
}

// Verification where a lattice one pitch off is the danger: a prediction 0.3 or 0.5 pitch off along
// the rows, with a sigma of half a pitch (as after a blurred stretch), on whole nodes and on nodes
// with a dark occluder (a shoe) over one outer column and beyond. A found lattice must be the true
// one (each found cell within 0.3 pitch of its rendered centre). The sticker's edge in the score
// (edge_weight) is what keeps it so: without it, a lattice one pitch off was accepted on an
// occluded node (measured: 1 of 16), with it none.
TEST(GridFinder, VerificationNeverTakesTheLatticeOnePitchOff) {
  const NodeModel model;
  GridFinderParams with_params, without_params;
  with_params.edge_weight = 1.0;
  without_params.edge_weight = 0.0;
  const GridFinder with(model, with_params), without(model, without_params);
  struct Count {
    int cases = 0, found_with = 0, wrong_with = 0, found_without = 0, wrong_without = 0;
  } whole, occluded;
  for (int i = 0; i < 8; ++i) {
    const sim::StillRequest request = viewRequest(1.25, (i * 45 + 10) * kDeg, 3100 + i);
    const sim::Still still = sim::renderStill(request);
    ASSERT_TRUE(still.truth.whole);
    const CameraModel camera = cameraOf(still.calibrated);
    const auto& t = still.truth.cell_centres;
    std::array<cv::Point2d, 9> truth_cells;
    for (int k = 0; k < 9; ++k) truth_cells[k] = cv::Point2d(t[k]);
    const cv::Point2d x_step = 0.5 * (cv::Point2d(t[2] - t[0]));  // one pitch along the rows
    const cv::Point2d down = 0.5 * (cv::Point2d(t[6] - t[0]));    // one pitch down the columns
    const double pitch = cv::norm(x_step);
    // The occluder: over the column of cells 2, 5, 8 from 0.6 pitch before it to 3 pitches past.
    cv::Mat shod = still.image.clone();
    std::vector<cv::Point> shoe;
    for (const cv::Point2d& p : {cv::Point2d(t[2]) - 0.6 * x_step - 1.5 * down, cv::Point2d(t[2]) + 3.0 * x_step - 1.5 * down,
                                 cv::Point2d(t[8]) + 3.0 * x_step + 1.5 * down, cv::Point2d(t[8]) - 0.6 * x_step + 1.5 * down})
      shoe.emplace_back(cvRound(p.x), cvRound(p.y));
    cv::fillConvexPoly(shod, shoe, cv::Scalar(18));
    for (double offset : {0.3, -0.3, 0.5, -0.5}) {
      std::array<cv::Point2d, 9> predicted;
      for (int k = 0; k < 9; ++k) predicted[k] = cv::Point2d(t[k]) + offset * x_step;
      const GridPrediction prediction = predictionAt(predicted, still.truth.code_px, pitch, 0.5, 1.6, 2.5);
      auto judge = [&](const NodeGrid& grid, int* found, int* wrong) {
        if (!grid.found) return;
        ++*found;
        if (worstFoundCellPx(grid, truth_cells) > 0.3 * pitch) ++*wrong;
      };
      for (Count* count : {&whole, &occluded}) {
        const cv::Mat& image = count == &whole ? still.image : shod;
        ++count->cases;
        judge(with.verify(image, prediction, camera), &count->found_with, &count->wrong_with);
        judge(without.verify(image, prediction, camera), &count->found_without, &count->wrong_without);
      }
    }
  }
  for (const Count* count : {&whole, &occluded})
    std::printf("%s nodes, prediction 0.3 - 0.5 pitch off: %d cases; found with the edge score %d (one pitch off %d), "
                "without %d (one pitch off %d)\n", count == &whole ? "whole" : "occluded", count->cases,
                count->found_with, count->wrong_with, count->found_without, count->wrong_without);
  EXPECT_EQ(whole.wrong_with, 0);
  EXPECT_EQ(occluded.wrong_with, 0);
  EXPECT_GE(whole.found_with, whole.cases * 3 / 4) << "the edge score must not cost whole nodes";
}

// A pallet's edge over a node's outer row (the occluded mixed walk's misses, 19.0 - 19.2 s): the lattice
// a pitch towards the pallet takes its edge for a row of cells and fits about as well as the true one,
// the sticker's edge cannot tell (the pallet covers it), and the frame used to give no fix. The solid
// cell 0 tells (solid_tiebreak_ratio): the true lattice's cell 0 is clearly the darkest of its places that
// answer as cells; the pallet's flat face answers as none. The pallet over the row of cell 0 instead
// hides it: then nothing may be taken a pitch off. The prediction 0.3 - 0.5 pitch off along the columns,
// its sigma a pitch. A lattice found a pitch off (a found cell over 0.3 pitch from its rendered centre)
// must give no fix (PoseEstimator refuses it by the solid cell, as in the pipeline).
TEST(GridFinder, VerificationTellsALatticeUnderAPalletEdgeByTheSolidCell) {
  const NodeModel model;
  GridFinderParams with_params, without_params;
  without_params.solid_tiebreak_ratio = 0.0;
  const GridFinder with(model, with_params), without(model, without_params);
  struct Count {
    int cases = 0, found_with = 0, wrong_with = 0, found_without = 0, wrong_without = 0;
  } far_row, solid_row;
  std::mt19937 rng(41);
  std::normal_distribution<double> grain(0.0, 6.0);
  for (int i = 0; i < 8; ++i) {
    const sim::StillRequest request = viewRequest(1.25, (i * 45 + 10) * kDeg, 3700 + i);
    const sim::Still still = sim::renderStill(request);
    ASSERT_TRUE(still.truth.whole);
    const CameraModel camera = cameraOf(still.calibrated);
    const NodeMap map = mapWith(request);
    PoseEstimator estimator(map.model(), &map, PoseEstimatorParams());
    const auto& t = still.truth.cell_centres;
    std::array<cv::Point2d, 9> truth_cells;
    for (int k = 0; k < 9; ++k) truth_cells[k] = cv::Point2d(t[k]);
    const cv::Point2d across = 0.5 * (cv::Point2d(t[2] - t[0]));  // one pitch along the rows
    const cv::Point2d down = 0.5 * (cv::Point2d(t[6] - t[0]));    // one pitch down the columns
    const double pitch = cv::norm(down);
    for (Count* count : {&far_row, &solid_row}) {
      // The pallet: from 0.55 pitch past the middle row's centre over the far row (cells 6 - 8), or over
      // the row of cell 0, to 3 pitches beyond and 2 pitches to either side; a flat dark face with grain.
      const double sign = count == &far_row ? 1.0 : -1.0;
      const cv::Point2d edge = cv::Point2d(t[4]) + sign * 0.55 * down, beyond = cv::Point2d(t[4]) + sign * 4.0 * down;
      std::vector<cv::Point> pallet;
      for (const cv::Point2d& p : {edge - 2.0 * across, edge + 2.0 * across, beyond + 2.0 * across, beyond - 2.0 * across})
        pallet.emplace_back(cvRound(p.x), cvRound(p.y));
      cv::Mat face(still.image.size(), CV_8UC1, cv::Scalar(0));
      cv::fillConvexPoly(face, pallet, cv::Scalar(255));
      cv::Mat image = still.image.clone();
      for (int y = 0; y < image.rows; ++y)
        for (int x = 0; x < image.cols; ++x)
          if (face.at<unsigned char>(y, x)) image.at<unsigned char>(y, x) = cv::saturate_cast<unsigned char>(55 + grain(rng));
      for (double offset : {0.3, -0.3, 0.5, -0.5}) {
        std::array<cv::Point2d, 9> predicted;
        for (int k = 0; k < 9; ++k) predicted[k] = cv::Point2d(t[k]) + offset * down;
        const GridPrediction prediction = predictionAt(predicted, still.truth.code_px, pitch, 1.0, 1.6, 2.5);
        auto judge = [&](const NodeGrid& grid, int* found, int* wrong) {
          if (!grid.found) return;
          ++*found;
          // A lattice a pitch off that PoseEstimator's own solid-cell check refuses gives no fix.
          if (worstFoundCellPx(grid, truth_cells) > 0.3 * pitch && estimator.estimate(image, camera, grid, nullptr).fix)
            ++*wrong;
        };
        ++count->cases;
        judge(with.verify(image, prediction, camera), &count->found_with, &count->wrong_with);
        judge(without.verify(image, prediction, camera), &count->found_without, &count->wrong_without);
      }
    }
  }
  for (const Count* count : {&far_row, &solid_row})
    std::printf("pallet over the %s row, prediction 0.3 - 0.5 pitch off: %d cases; found with the solid-cell "
                "tiebreak %d (one pitch off with a fix %d), without %d (one pitch off with a fix %d)\n",
                count == &far_row ? "far" : "solid cell's", count->cases, count->found_with, count->wrong_with,
                count->found_without, count->wrong_without);
  EXPECT_EQ(far_row.wrong_with, 0);
  EXPECT_EQ(solid_row.wrong_with, 0);
  EXPECT_EQ(far_row.wrong_without, 0);
  EXPECT_GE(far_row.found_with, far_row.found_without + 16)
      << "if the lattice alone finds these, the test no longer tests the tiebreak";
}

// The occluded fast walk of seed 2 (the partial bag's scene) at 12.14 s, rendered as benchmark_pipeline
// --tracking --occluders renders it: a pallet's edge across the node's far row (cells 6 - 8 covered, about
// as dark as the solid square), the sticker smeared 21 px. After the bag's gap the tracker predicted the
// node 0.8 pitch towards the row of cell 0, sigma half a pitch: the lattice a pitch that way (its row of
// cell 0 on the floor past the sticker) fits best, with the solid square on its cell 3. Verification must
// move it onto the true lattice: the pallet's edge answers as a cell as dark as the solid square, but its
// darkness runs on past its place, so it is no square and does not compete (it did, and the frame gave no
// fix). The prediction 0.6 - 1.0 pitch ahead and up to 0.3 pitch aside.
TEST(GridFinder, VerificationMovesALatticeAPitchOffOntoTheTrueOneBesideAPallet) {
  const std::uint64_t seed = 2;
  const test_support::RenderedWalk w("fast", seed, 20.0);  // as benchmark_pipeline --tracking --duration 20
  const double exposure_s = w.scenario.conditions.exposure_ms * 1e-3;
  const int k = 182;  // the benchmark's frame at 12.14 s
  const double start = k / 15.0, mid = start + 0.5 * exposure_s;
  const sim::ExposurePath path = [&](double f) { return w.walk.cameraInMap(start + f * exposure_s); };
  std::vector<sim::FloorOccluder> occluders = sim::palletOccluders(*w.warehouse, w.walk.startNodeId());
  for (const sim::FloorOccluder& foot : w.walk.feetAt(mid)) occluders.push_back(foot);
  const sim::RenderedFrame frame =
      w.renderer.render(path, w.scenario.conditions, sim::mixSeed(seed, 0xbe7c, k), occluders);
  // The node with the far row covered and the other six cells visible.
  const sim::NodeInView* node = nullptr;
  for (const sim::NodeCells& c : w.renderer.cellsInView(path, occluders))
    if (c.visible_mask == 0x3f)
      for (const auto& n : frame.nodes)
        if (n.id == c.id) node = &n;
  ASSERT_NE(node, nullptr) << "the walk no longer shows the scene this test is about";
  const auto& t = node->cell_centres;
  std::array<cv::Point2d, 9> truth_cells;
  for (int c = 0; c < 9; ++c) truth_cells[c] = cv::Point2d(t[c]);
  const cv::Point2d towards_cell0_row = 0.5 * (truth_cells[0] - truth_cells[6]);  // one pitch
  const cv::Point2d along_row = 0.5 * (truth_cells[2] - truth_cells[0]);
  const double pitch = cv::norm(towards_cell0_row);
  // The smear the tracker predicts: the node's travel over the exposure.
  const GroundNode* mapped = w.warehouse->trueMap().find(node->id);
  ASSERT_NE(mapped, nullptr);
  const Pose node_in_map = nodeInMap(*mapped, w.warehouse->trueMap().floorHeight());
  auto nodeInCameraAt = [&](double f) { return sim::toCorePose(path(f)).inverse() * node_in_map; };
  const CameraModel& camera = w.camera;
  const cv::Point2d travel = camera.project({cv::Point3d(0, 0, 0)}, nodeInCameraAt(1.0)).front() -
                             camera.project({cv::Point3d(0, 0, 0)}, nodeInCameraAt(0.0)).front();
  PoseEstimator estimator(w.surveyed.model(), &w.surveyed, PoseEstimatorParams());
  const GridFinder finder(w.model, GridFinderParams());
  int cases = 0, right_fixes = 0, pitch_off = 0, wrong_fixes = 0;
  for (double ahead : {0.6, 0.8, 1.0})
    for (double aside : {-0.3, 0.0, 0.3}) {
      std::array<cv::Point2d, 9> predicted;
      for (int c = 0; c < 9; ++c) predicted[c] = truth_cells[c] + ahead * towards_cell0_row + aside * along_row;
      GridPrediction prediction = predictionAt(predicted, node->code_px, pitch, 0.5, 2.0, 2.5);
      prediction.blur_px = cv::Vec2d(travel.x, travel.y);
      prediction.node_in_camera = nodeInCameraAt(0.5);
      ++cases;
      const NodeGrid grid = finder.verify(frame.image, prediction, camera);
      if (!grid.found) continue;
      const bool right = worstFoundCellPx(grid, truth_cells) <= 0.3 * pitch;
      const bool fix = estimator.estimate(frame.image, camera, grid, nullptr).fix;
      pitch_off += !right;
      right_fixes += right && fix;
      wrong_fixes += !right && fix;
      EXPECT_FALSE(!right && fix) << "prediction " << ahead << " pitch ahead, " << aside << " aside: a fix a pitch off";
    }
  // Where the prediction lies on the lattice a pitch off, the true one may be too far from it to be taken;
  // PoseEstimator's solid-cell check then refuses that lattice (no fix, the safe side).
  std::printf("[ measured ] the occluded fast walk at 12.14 s (smear %.1f px), prediction 0.6 - 1.0 pitch towards "
              "cell 0's row: %d cases, the true lattice with a fix %d, a lattice a pitch off %d (with a fix %d)\n",
              cv::norm(travel), cases, right_fixes, pitch_off, wrong_fixes);
  EXPECT_EQ(wrong_fixes, 0);
  EXPECT_GE(right_fixes, cases * 2 / 3);
}

// A pallet's board over an outer row of a node, its edge across that row's codes (a third to two thirds
// of each code covered): each half-covered code answers from its part in view, and its refined centre is
// pulled that way (the occluded fast walk of seed 2, 12.3 - 12.5 s: a row of them gave fixes 4 - 7 cm off).
// Verification drops such cells (occluded_cell_asymmetry): every found cell within 0.1 pitch of its
// rendered centre, the half-covered ones not found. The same nodes unoccluded, near, far, oblique and
// smeared, keep all nine cells. The prediction 0.1 pitch off, its sigma 0.1 pitch.
TEST(GridFinder, VerificationDropsCodesHalfUnderAnOccluder) {
  const NodeModel model;
  GridFinderParams with_params, without_params;
  without_params.occluded_cell_asymmetry = 0.0;
  const GridFinder with(model, with_params), without(model, without_params);
  std::mt19937 rng(47);
  std::normal_distribution<double> grain(0.0, 6.0);
  int views = 0, clean_whole = 0, occluded_found = 0, occluded_half_found = 0, pulled_with = 0, pulled_without = 0;
  double worst_with = 0.0, worst_without = 0.0;
  for (int i = 0; i < 16; ++i) {
    const double tilt_deg = i % 3 == 0 ? 35.0 : 50.0;
    sim::StillRequest request = viewRequest(0.9 + 0.05 * (i % 8), (i * 29 + 13) * kDeg, 4700 + i, tilt_deg);
    if (i % 4 == 1) request.linear_velocity = {0.6, 0.3, 0.0};  // smeared over a few pixels
    const sim::Still still = sim::renderStill(request);
    if (!still.truth.whole) continue;
    ++views;
    const CameraModel camera = cameraOf(still.calibrated);
    const auto& t = still.truth.cell_centres;
    std::array<cv::Point2d, 9> truth_cells, predicted;
    for (int k = 0; k < 9; ++k) truth_cells[k] = cv::Point2d(t[k]);
    const cv::Point2d centre(t[4]), across = 0.5 * cv::Point2d(t[2] - t[0]), down = 0.5 * cv::Point2d(t[6] - t[0]);
    const double pitch = 0.5 * (cv::norm(across) + cv::norm(down));
    for (int k = 0; k < 9; ++k) predicted[k] = truth_cells[k] + 0.1 * across;
    const GridPrediction prediction = predictionAt(predicted, still.truth.code_px, pitch, 0.1, 0.6, 1.5);
    const NodeGrid clean = with.verify(still.image, prediction, camera);
    clean_whole += clean.found && clean.cellsFound() == 9;
    EXPECT_TRUE(clean.found && clean.cellsFound() == 9) << "view " << i << ": " << clean.cellsFound() << " cells";
    // The board: over the row of cells 6 - 8 (or the column of 2, 5, 8), its edge at 1 + f pitches past the
    // centre, f in 0.08 - 0.17 (the code's half-side is 0.25 pitch): a third to two thirds of each covered.
    const bool rows = i % 2 == 0;
    const cv::Point2d u = rows ? across : down, v = rows ? down : across;
    const double edge = 0.92 + 0.09 * ((i / 2) % 2);
    const cv::Mat image = withBoard(still.image, centre, u, v, edge, 4.0, 3.0, 95.0, grain, rng);
    const int covered[3] = {rows ? 6 : 2, rows ? 7 : 5, 8};
    for (const GridFinder* finder : {&with, &without}) {
      const NodeGrid grid = finder->verify(image, prediction, camera);
      if (!grid.found) continue;
      const double worst = worstFoundCellPx(grid, truth_cells) / pitch;
      const bool pulled = worst > 0.1;
      if (finder == &with) {
        ++occluded_found;
        worst_with = std::max(worst_with, worst);
        pulled_with += pulled;
        for (int k : covered) occluded_half_found += grid.cell_found[k];
        EXPECT_FALSE(pulled) << "view " << i << ": a found cell " << worst << " pitch off its centre";
      } else {
        worst_without = std::max(worst_without, worst);
        pulled_without += pulled;
      }
    }
  }
  std::printf("[ measured ] %d views: unoccluded, all nine cells in %d; a board over half a row: found in %d, the "
              "half-covered codes found %d times, worst found cell %.2f pitch off (views over 0.1 pitch: %d); with "
              "occluded_cell_asymmetry 0: worst %.2f pitch (views over 0.1 pitch: %d)\n",
              views, clean_whole, occluded_found, occluded_half_found, worst_with, pulled_with, worst_without,
              pulled_without);
  EXPECT_GE(views, 12);
  EXPECT_GE(occluded_found, views - 2) << "six cells remain: the node must still be verified";
  EXPECT_GT(pulled_without, views / 4) << "if the half-covered codes do not pull, the test no longer tests";
}

// A node cut by the image border (a row or column outside the image, its remains at the edge or not),
// the prediction 0.3 or 0.5 pitch off across the cut with a sigma of half a pitch. A lattice one pitch
// off then fits about as well as the true one (six dark cells each), and verification used to give up
// (seed 8's partial nodes, README). The sticker's edge (margin_paper_ratio) tells them apart. A found
// lattice must be the true one (each found cell within 0.3 pitch of its rendered centre).
TEST(GridFinder, VerificationReadsANodeCutByTheBorderFromTheStickersEdge) {
  const NodeModel model;
  GridFinderParams with_params, without_params;
  without_params.margin_paper_ratio = 0.0;
  // The edge's tiebreak alone: the solid cell's (solid_tiebreak_ratio) finds some of these too.
  with_params.solid_tiebreak_ratio = without_params.solid_tiebreak_ratio = 0.0;
  const GridFinder with(model, with_params), without(model, without_params);
  int cases = 0, found_with = 0, wrong_with = 0, found_without = 0, wrong_without = 0;
  for (int i = 0; i < 24; ++i) {
    // Near (codes of about 30 px, as at the image's bottom), the rows about along the cut (within 12 deg).
    sim::StillRequest request = viewRequest(1.05, (90 * (i % 4) + 8 * (i / 4) - 12) * kDeg, 3500 + i);
    // Walking at 1.5 m/s: a smear of about a third of a pitch, as predicted (the tracker's blur vector).
    const double speed_m_s = 1.5, heading = 0.9 * i;
    walkAt(&request, speed_m_s, heading);
    const sim::Still still = sim::renderStill(request);
    ASSERT_TRUE(still.truth.whole);
    const CameraModel camera = cameraOf(still.calibrated);
    const cv::Vec2d blur_px = travelOverExposure(request, still, camera);
    // The border that cuts (left, top, right, bottom) past three cells: their centres 0.2 or 0.35 pitch
    // inside (most of each cell in view, not counted so by a prediction a third of a pitch or more
    // outwards), or halfway to the next cells.
    const CutView view = cutAt(still, i % 4, (i / 4) % 3 == 0 ? -0.2 : (i / 4) % 3 == 1 ? -0.35 : 0.5);
    const cv::Mat& image = view.image;
    const std::array<cv::Point2d, 9>& t = view.cells;
    const double pitch = view.pitch;
    for (double offset : {0.3, -0.3, -0.4, -0.5}) {
      std::array<cv::Point2d, 9> predicted;
      for (int k = 0; k < 9; ++k) predicted[k] = t[k] + offset * pitch * view.inwards;
      GridPrediction prediction = predictionAt(predicted, still.truth.code_px, pitch, 0.5, 1.6, 2.5);
      prediction.blur_px = blur_px;
      auto judge = [&](const NodeGrid& grid, int* found, int* wrong) {
        if (!grid.found) return;
        ++*found;
        if (worstFoundCellPx(grid, t) > 0.3 * pitch) ++*wrong;
      };
      ++cases;
      judge(with.verify(image, prediction, camera), &found_with, &wrong_with);
      judge(without.verify(image, prediction, camera), &found_without, &wrong_without);
    }
  }
  std::printf("nodes cut by the border, prediction 0.3 - 0.5 pitch off: %d cases; found with the edge tiebreak %d "
              "(one pitch off %d), without %d (one pitch off %d)\n",
              cases, found_with, wrong_with, found_without, wrong_without);
  EXPECT_EQ(wrong_with, 0);
  EXPECT_EQ(wrong_without, 0);
  // Measured: 96 of 96 with the tiebreak, 83 without (61 and 46 while verification counted the cells in
  // view at the predicted place, not where the lattice fits: 5 needed).
  EXPECT_GE(found_with, cases / 2);
  EXPECT_GE(found_with, found_without + 8) << "if the lattice alone finds these, the test no longer tests the tiebreak";
}

// A node entering the view after a gap: two rows in view (the border halfway between the outer and the
// middle row), the prediction 0.6 - 1.0 pitch outwards (two sigmas of a prediction carried a metre), so
// that it puts the inner row where the middle one is and only three cells in view. Verification takes
// the cells in view where the lattice fits, not where it was predicted: found, and never a pitch off.
// (Before, every case failed: "3 of the 9 cells are in view, 5 needed".)
TEST(GridFinder, VerificationFindsANodeEnteringTheViewWithThePredictionARowOff) {
  const NodeModel model;
  const GridFinder finder(model, GridFinderParams());
  int cases = 0, found = 0, wrong = 0, six = 0;
  for (int i = 0; i < 16; ++i) {
    sim::StillRequest request = viewRequest(1.05, (90 * (i % 4) + 6 * (i / 4) - 9) * kDeg, 3600 + i);
    const sim::Still still = sim::renderStill(request);
    ASSERT_TRUE(still.truth.whole);
    const CameraModel camera = cameraOf(still.calibrated);
    // The border (left, top, right, bottom) halfway between the outer and the middle row.
    const CutView view = cutAt(still, i % 4, 0.5);
    const cv::Mat& image = view.image;
    const std::array<cv::Point2d, 9>& t = view.cells;
    const double pitch = view.pitch;
    const cv::Point2d inwards = view.inwards;
    // Along the border too: the prediction is off in both directions.
    const cv::Point2d along = view.along_x ? cv::Point2d(0, 1) : cv::Point2d(1, 0);
    for (double offset : {-0.6, -0.8, -0.9, -1.0}) {
      std::array<cv::Point2d, 9> predicted;
      for (int k = 0; k < 9; ++k) predicted[k] = t[k] + offset * pitch * inwards + 0.15 * pitch * (i % 3 - 1) * along;
      const GridPrediction prediction = predictionAt(predicted, still.truth.code_px, pitch, 0.5, 1.6, 2.5);
      ++cases;
      const NodeGrid grid = finder.verify(image, prediction, camera);
      if (!grid.found) continue;
      ++found;
      double worst = 0;
      int cells = 0;
      for (int k = 0; k < 9; ++k)
        if (grid.cell_found[k]) worst = std::max(worst, cv::norm(cv::Point2d(grid.lattice_px[k]) - t[k])), ++cells;
      wrong += worst > 0.3 * pitch;
      six += cells == 6;
    }
  }
  std::printf("a node entering the view, two rows in it, the prediction 0.6 - 1.0 pitch outwards: %d cases, found "
              "%d (%d with all six cells), one pitch off %d\n", cases, found, six, wrong);
  EXPECT_EQ(wrong, 0);
  EXPECT_GE(found, cases / 2);
}

// Smeared over one to two cell pitches (10 ms exposures at 2.6 - 5.1 m/s), the cells of a column run into
// one band and no lattice answers; the smeared sticker's fit places the cells from a prediction 0.2 -
// 0.3 pitch off. Also with a continuous smear (many sub-exposures, unlike the renderer's default of
// 12 discrete copies), with the smear predicted 0.4 times too short, and never on bare floor.
TEST(GridFinder, SmearedStickerIsFittedWhereTheCellsRunTogether) {
  const NodeModel model;
  const GridFinder finder(model, GridFinderParams());
  int cases = 0, lattice_found = 0, fitted = 0, floor_cases = 0, floor_accepted = 0;
  std::vector<double> errors_pitch, smear_ratios;
  for (int i = 0; i < 6; ++i)
    for (int continuous = 0; continuous < 2; ++continuous) {
      sim::StillRequest request = viewRequest(1.25, (i * 60 + 10) * kDeg, 3300 + i);
      request.conditions.exposure_ms = 10.0;
      if (continuous) request.conditions.max_sub_exposures = 96, request.conditions.sub_exposure_step_px = 0.5;
      const double speed_m_s = 2.6 + 0.5 * i, heading = 0.7 * i;
      walkAt(&request, speed_m_s, heading);
      const sim::Still still = sim::renderStill(request);
      ASSERT_TRUE(still.truth.whole);
      const CameraModel camera = cameraOf(still.calibrated);
      const auto& t = still.truth.cell_centres;
      const double pitch = 0.5 * cv::norm(cv::Point2d(t[2] - t[0]));
      const cv::Vec2d travel = travelOverExposure(request, still, camera);
      ASSERT_GT(cv::norm(travel), 0.8 * pitch) << "the smear must reach a pitch for this test";
      const cv::Point2d offset = (0.2 + 0.02 * i) * pitch * cv::Point2d(std::cos(1.3 * i), std::sin(1.3 * i));
      std::array<cv::Point2d, 9> predicted;
      for (int k = 0; k < 9; ++k) predicted[k] = cv::Point2d(t[k]) + offset;
      GridPrediction prediction = predictionAt(predicted, still.truth.code_px, pitch, 0.15, 0.6, 1.5);
      for (int k = 0; k < 4; ++k) prediction.corners_px[k] = cv::Point2f(cv::Point2d(still.truth.sticker_corners[k]) + offset);
      // Half the views with the smear predicted at 0.4 of its length (exposure_s left at 4 ms for a 10 ms
      // exposure): the fit's length search must find it.
      const double predicted_share = i % 2 ? 0.4 : 1.0;
      prediction.blur_px = predicted_share * travel;
      ++cases;
      if (predicted_share == 1.0) {
        ASSERT_TRUE(finder.blurCallsForModel(prediction));
      }
      const NodeGrid lattice = finder.verify(still.image, prediction, camera);
      lattice_found += lattice.found;
      const NodeGrid grid = finder.fitBlurred(still.image, prediction);
      if (grid.found) {
        ++fitted;
        EXPECT_TRUE(grid.labelled && grid.by_blur_model);
        EXPECT_GT(grid.pixel_sigma_px, 0.0);
        // The smear's length as fitted, over the true travel (1: measured exactly).
        smear_ratios.push_back(grid.smear_factor * predicted_share);
        double worst = 0.0;
        for (int k = 0; k < 9; ++k)
          if (grid.cell_found[k]) worst = std::max(worst, cv::norm(cv::Point2d(grid.lattice_px[k]) - cv::Point2d(t[k])));
        errors_pitch.push_back(worst / pitch);
      }
      // Bare floor: the prediction four pitches off the sticker, searched only 0.3 pitch around.
      GridPrediction floor_only = prediction;
      const cv::Point2d away = 4.0 * pitch * cv::Point2d(-offset.y, offset.x) / cv::norm(offset);
      for (auto& c : floor_only.cells_px) c = cv::Point2f(cv::Point2d(c) + away);
      for (auto& c : floor_only.corners_px) c = cv::Point2f(cv::Point2d(c) + away);
      floor_only.window += cv::Point(cvRound(away.x), cvRound(away.y));
      floor_only.search_radius_px = 0.3 * pitch;
      const bool in_image = cv::Rect(0, 0, still.image.cols, still.image.rows).contains(cv::Point(floor_only.cells_px[4]));
      if (in_image) {
        ++floor_cases;
        floor_accepted += finder.fitBlurred(still.image, floor_only).found;
      }
    }
  std::sort(errors_pitch.begin(), errors_pitch.end());
  const double worst = errors_pitch.empty() ? 1.0 : errors_pitch.back();
  const double median = errors_pitch.empty() ? 1.0 : errors_pitch[errors_pitch.size() / 2];
  std::printf("smeared 0.8 - 2 pitches: %d cases; the lattice verified %d, the smeared-sticker fit %d; its worst cell "
              "median %.3f, max %.3f pitch; bare floor accepted %d of %d\n",
              cases, lattice_found, fitted, median, worst, floor_accepted, floor_cases);
  EXPECT_GE(fitted, cases - 1);
  EXPECT_LT(median, 0.1);
  EXPECT_LT(worst, 0.25);
  EXPECT_GT(floor_cases, 0);
  EXPECT_EQ(floor_accepted, 0);
  // The fitted smear measures the exposure (ExposureEstimator): its length over the true travel.
  std::sort(smear_ratios.begin(), smear_ratios.end());
  ASSERT_FALSE(smear_ratios.empty());
  const double ratio_median = smear_ratios[smear_ratios.size() / 2];
  std::printf("fitted smear over the true travel: median %.3f, range %.3f - %.3f (%zu fits)\n", ratio_median,
              smear_ratios.front(), smear_ratios.back(), smear_ratios.size());
  EXPECT_NEAR(ratio_median, 1.0, 0.15);
  EXPECT_GT(smear_ratios.front(), 0.6);
  EXPECT_LT(smear_ratios.back(), 1.5);
}

// A smeared sticker (1 - 2 pitches of travel) that the image border cuts, 0.9 pitch from its centre
// (its outer row or column of codes out of view or cut): the fit reads only the image, so it places the
// sticker from its part in view, and the side check (blur_fit_max_side_shift) refuses a placement one
// side holds against the rest. Without the check a cut sticker is not fitted at all.
TEST(GridFinder, SmearedStickerCutByTheBorderIsFittedFromItsPartInView) {
  const NodeModel model;
  const GridFinderParams defaults;
  GridFinderParams unchecked_params = defaults;
  unchecked_params.blur_fit_max_side_shift = 0.0;
  const GridFinder finder(model, defaults), unchecked(model, unchecked_params);
  int cases = 0, fitted = 0, fitted_unchecked = 0, cells_out_of_view_found = 0;
  std::vector<double> errors_pitch;
  for (int i = 0; i < 12; ++i) {
    sim::StillRequest request = viewRequest(1.25, (i * 47 + 10) * kDeg, 3700 + i);
    request.conditions.exposure_ms = 10.0;
    const double speed_m_s = 2.6 + 0.2 * i, heading = 0.7 * i;
    walkAt(&request, speed_m_s, heading);
    const sim::Still still = sim::renderStill(request);
    if (!still.truth.whole) continue;
    const CameraModel camera = cameraOf(still.calibrated);
    const auto& t = still.truth.cell_centres;
    const double pitch = 0.5 * cv::norm(cv::Point2d(t[2] - t[0]));
    const cv::Vec2d travel = travelOverExposure(request, still, camera);
    if (cv::norm(travel) < 0.8 * pitch) continue;
    // The border 0.9 pitch from the centre: on the left, right, top or bottom.
    const cv::Point2d centre(t[4]);
    const int side = i % 4;
    cv::Rect kept(0, 0, still.image.cols, still.image.rows);
    if (side == 0) kept.x = cvRound(centre.x - 0.9 * pitch), kept.width -= kept.x;
    if (side == 1) kept.width = cvRound(centre.x + 0.9 * pitch);
    if (side == 2) kept.y = cvRound(centre.y - 0.9 * pitch), kept.height -= kept.y;
    if (side == 3) kept.height = cvRound(centre.y + 0.9 * pitch);
    kept &= cv::Rect(0, 0, still.image.cols, still.image.rows);
    const cv::Mat image = still.image(kept).clone();
    const cv::Point2d shift(-kept.x, -kept.y);
    std::array<cv::Point2d, 9> truth_cells;
    for (int k = 0; k < 9; ++k) truth_cells[k] = cv::Point2d(t[k]) + shift;
    ++cases;
    const cv::Point2d offset = 0.2 * pitch * cv::Point2d(std::cos(1.3 * i), std::sin(1.3 * i));
    std::array<cv::Point2d, 9> predicted;
    for (int k = 0; k < 9; ++k) predicted[k] = truth_cells[k] + offset;
    GridPrediction prediction = predictionAt(predicted, still.truth.code_px, pitch, 0.15, 0.6, 1.5);
    for (int k = 0; k < 4; ++k)
      prediction.corners_px[k] = cv::Point2f(cv::Point2d(still.truth.sticker_corners[k]) + shift + offset);
    prediction.blur_px = travel;
    const NodeGrid grid = finder.fitBlurred(image, prediction);
    fitted_unchecked += unchecked.fitBlurred(image, prediction).found;
    if (!grid.found) continue;
    ++fitted;
    const double half_code = 0.5 * still.truth.code_px;
    for (int k = 0; k < 9; ++k) {
      if (!grid.cell_found[k]) continue;
      const cv::Point2d& c = truth_cells[k];
      cells_out_of_view_found += !(c.x - half_code >= 0 && c.y - half_code >= 0 && c.x + half_code <= image.cols - 1 &&
                                   c.y + half_code <= image.rows - 1);
    }
    errors_pitch.push_back(worstFoundCellPx(grid, truth_cells) / pitch);
    EXPECT_LT(errors_pitch.back(), 0.25) << "view " << i << ": " << grid.detail;
  }
  std::sort(errors_pitch.begin(), errors_pitch.end());
  const double median = errors_pitch.empty() ? 1.0 : errors_pitch[errors_pitch.size() / 2];
  std::printf("[ measured ] %d smeared stickers cut by the border: fitted %d (without the side check %d), worst "
              "cell median %.3f, max %.3f pitch; cells counted out of view %d\n",
              cases, fitted, fitted_unchecked, median, errors_pitch.empty() ? 1.0 : errors_pitch.back(),
              cells_out_of_view_found);
  EXPECT_GE(cases, 8);
  EXPECT_GE(fitted, cases - 2);
  EXPECT_EQ(fitted_unchecked, 0);
  EXPECT_LT(median, 0.1);
  EXPECT_EQ(cells_out_of_view_found, 0);
}

// A smeared sticker (0.8 - 2 pitches of travel) with a pallet's board over its outer row, the board's edge
// 0.9 - 1.2 pitches past the centre (over half the row's codes and the sticker's margin past them) and
// smeared along the same travel: the occluded mixed walk's misses at 3.3 - 3.5 s and 7.3 s, where least
// squares bent the smear and the grey levels to explain the board and fell under blur_fit_min_r2. The
// robust fit (blur_fit_outlier_sigmas) fits more of these views, none worse than least squares. A board
// over the sticker's end can still mislead both fits (the sticker fitted as one that ends at the board,
// 0.3 - 0.75 pitch off); the side check (blur_fit_max_side_shift) refuses those, and every unoccluded view
// is still fitted by the defaults (robust, with the check) within a tenth of a pitch.
TEST(GridFinder, SmearedFitLeavesAnOccluderOut) {
  const NodeModel model;
  const GridFinderParams defaults;
  ASSERT_GT(defaults.blur_fit_outlier_sigmas, 0.0);
  ASSERT_GT(defaults.blur_fit_max_side_shift, 0.0);
  GridFinderParams robust_params = defaults, least_squares_params = defaults;
  robust_params.blur_fit_max_side_shift = 0.0;
  least_squares_params.blur_fit_outlier_sigmas = 0.0, least_squares_params.blur_fit_max_side_shift = 0.0;
  const GridFinder checked(model, defaults), robust(model, robust_params), least_squares(model, least_squares_params);
  std::mt19937 rng(53);
  std::normal_distribution<double> grain(0.0, 5.0);
  int cases = 0, fitted = 0, fitted_least_squares = 0, off_robust = 0, off_least_squares = 0;
  int fitted_checked = 0, off_checked = 0;
  double worst_clean = 0.0, worst_checked = 0.0;
  for (int i = 0; i < 8; ++i) {
    sim::StillRequest request = viewRequest(1.25, (i * 45 + 20) * kDeg, 5300 + i);
    request.conditions.exposure_ms = 10.0;
    request.conditions.max_sub_exposures = 96, request.conditions.sub_exposure_step_px = 0.5;
    const double speed_m_s = 2.6 + 0.3 * i, heading = 0.9 * i;
    walkAt(&request, speed_m_s, heading);
    const sim::Still still = sim::renderStill(request);
    if (!still.truth.whole) continue;
    const CameraModel camera = cameraOf(still.calibrated);
    const auto& t = still.truth.cell_centres;
    std::array<cv::Point2d, 9> truth_cells;
    for (int k = 0; k < 9; ++k) truth_cells[k] = cv::Point2d(t[k]);
    const cv::Point2d centre(t[4]), across = 0.5 * cv::Point2d(t[2] - t[0]), down = 0.5 * cv::Point2d(t[6] - t[0]);
    const double pitch = 0.5 * (cv::norm(across) + cv::norm(down));
    const cv::Vec2d travel = travelOverExposure(request, still, camera);
    if (cv::norm(travel) < 0.8 * pitch) continue;
    ++cases;
    // The board over the row of cells 6 - 8 or the column of 2, 5, 8, smeared like the sticker.
    const bool rows = i % 2 == 0;
    const cv::Point2d u = rows ? across : down, v = rows ? down : across;
    const double edge = 0.9 + 0.1 * (i % 4);
    const cv::Mat image = withBoard(still.image, centre, u, v, edge, 5.0, 4.0, 90.0, grain, rng, travel);
    const cv::Point2d offset = 0.2 * pitch * cv::Point2d(std::cos(1.3 * i), std::sin(1.3 * i));
    std::array<cv::Point2d, 9> predicted;
    for (int k = 0; k < 9; ++k) predicted[k] = truth_cells[k] + offset;
    GridPrediction prediction = predictionAt(predicted, still.truth.code_px, pitch, 0.15, 0.6, 1.5);
    for (int k = 0; k < 4; ++k)
      prediction.corners_px[k] = cv::Point2f(cv::Point2d(still.truth.sticker_corners[k]) + offset);
    prediction.blur_px = travel;
    ASSERT_TRUE(checked.blurCallsForModel(prediction));
    const NodeGrid clean = checked.fitBlurred(still.image, prediction);
    EXPECT_TRUE(clean.found) << "view " << i << " unoccluded: " << clean.detail;
    if (clean.found) worst_clean = std::max(worst_clean, worstFoundCellPx(clean, truth_cells) / pitch);
    const NodeGrid grid = robust.fitBlurred(image, prediction), plain = least_squares.fitBlurred(image, prediction);
    const NodeGrid with_check = checked.fitBlurred(image, prediction);
    const double error = grid.found ? worstFoundCellPx(grid, truth_cells) / pitch : 0.0;
    const double error_least_squares = plain.found ? worstFoundCellPx(plain, truth_cells) / pitch : 0.0;
    const double error_checked = with_check.found ? worstFoundCellPx(with_check, truth_cells) / pitch : 0.0;
    fitted += grid.found, fitted_least_squares += plain.found, fitted_checked += with_check.found;
    off_robust += grid.found && error > 0.25, off_least_squares += plain.found && error_least_squares > 0.25;
    off_checked += with_check.found && error_checked > 0.25;
    worst_checked = std::max(worst_checked, error_checked);
    if (grid.found && plain.found) {
      EXPECT_LE(error, error_least_squares + 0.03) << "view " << i;
    }
    EXPECT_FALSE(with_check.found && error_checked > 0.25) << "view " << i << ": " << with_check.detail;
  }
  std::printf("[ measured ] %d smeared views with a board over half a row: least squares fits %d (%d with a cell "
              "over a quarter pitch off), robust %d (%d), robust with the side check (the defaults) %d (%d, worst "
              "cell %.3f pitch); the same views unoccluded with the defaults: worst cell %.3f pitch\n",
              cases, fitted_least_squares, off_least_squares, fitted, off_robust, fitted_checked, off_checked,
              worst_checked, worst_clean);
  EXPECT_GE(cases, 6);
  EXPECT_GT(fitted - off_robust, fitted_least_squares - off_least_squares) << "the robust fit must gain views";
  EXPECT_GT(off_robust, 0) << "the views no longer show the misled fit the side check is for";
  EXPECT_GE(fitted_checked, fitted - off_robust) << "the side check must keep the robust fit's good views";
  EXPECT_LT(worst_clean, 0.1);
}

// A camera whose exposure is 2.5 times the one assumed (10 ms against exposure_s's 4 ms default): the
// predicted smear is 0.4 of the real one, too short to call for the smeared-sticker fit before the
// lattice. Tracked verification (verifyPredictedNode) fits it after the lattice fails, and the fits'
// smear measures the exposure (ExposureEstimator) within 15 %. Then, as the tracker does once one was
// measured, the same views predicted with that exposure: every smeared one is fitted first, within a
// quarter pitch. The slow views (under half a pitch of travel) stay the lattice's throughout.
TEST(GridFinder, TrackedVerificationMeasuresAnExposureLongerThanAssumed) {
  const NodeModel model;
  const GridFinder finder(model, GridFinderParams());
  const TrackerParams tracker;
  const double real_exposure_ms = 10.0;
  struct View {
    sim::Still still;
    CameraModel camera;
    cv::Vec2d travel;
    double pitch;
    std::array<cv::Point2d, 9> predicted;
    std::array<cv::Point2f, 4> corners;
    bool slow;
  };
  std::vector<View> views;
  for (int i = 0; i < 8; ++i) {
    // Smeared views (about 0.8 - 1.6 pitches of travel) and, for every third, a slow one.
    const bool slow = i % 3 == 2;
    sim::StillRequest request = viewRequest(1.25, (i * 45 + 20) * kDeg, 3500 + i);
    request.conditions.exposure_ms = real_exposure_ms;
    const double speed_m_s = slow ? 0.4 : 2.8 + 0.3 * i, heading = 0.9 * i;
    walkAt(&request, speed_m_s, heading);
    View v{sim::renderStill(request), CameraModel(), {}, 0.0, {}, {}, slow};
    ASSERT_TRUE(v.still.truth.whole);
    v.camera = cameraOf(v.still.calibrated);
    const auto& t = v.still.truth.cell_centres;
    v.pitch = 0.5 * cv::norm(cv::Point2d(t[2] - t[0]));
    v.travel = travelOverExposure(request, v.still, v.camera);
    const cv::Point2d offset = 0.2 * v.pitch * cv::Point2d(std::cos(1.1 * i), std::sin(1.1 * i));
    for (int k = 0; k < 9; ++k) v.predicted[k] = cv::Point2d(t[k]) + offset;
    for (int k = 0; k < 4; ++k) v.corners[k] = cv::Point2f(cv::Point2d(v.still.truth.sticker_corners[k]) + offset);
    views.push_back(std::move(v));
  }
  ExposureEstimator exposure;
  for (int pass = 0; pass < 2; ++pass) {
    // Pass 0: exposure_s's default; pass 1: the exposure pass 0 measured.
    const double assumed_s = pass == 0 ? tracker.exposure_s : exposure.exposureS();
    int smeared = 0, tracked = 0, by_model = 0, model_first = 0, slow_by_model = 0;
    double worst_by_model = 0.0, worst_all = 0.0;
    for (const View& v : views) {
      GridPrediction prediction = predictionAt(v.predicted, v.still.truth.code_px, v.pitch, 0.15, 0.6, 1.5);
      prediction.corners_px = v.corners;
      prediction.blur_px = v.travel * (assumed_s / (real_exposure_ms * 1e-3));
      PredictedNode gate;
      gate.node_id = 1;
      gate.centre_px = cv::Point2f(v.predicted[4]);
      gate.centre_covariance = cv::Matx22d::eye() * std::pow(0.15 * v.pitch, 2);
      const NodeGrid grid = verifyPredictedNode(finder, v.still.image, prediction, gate, tracker, v.camera);
      if (v.slow) {
        EXPECT_TRUE(grid.found) << "pass " << pass << ": " << grid.detail;
        slow_by_model += grid.found && grid.by_blur_model;
        continue;
      }
      ++smeared;
      model_first += finder.blurCallsForModel(prediction);
      if (!grid.found) continue;
      ++tracked;
      double worst = 0.0;
      for (int k = 0; k < 9; ++k)
        if (grid.cell_found[k])
          worst = std::max(worst, cv::norm(cv::Point2d(grid.lattice_px[k]) - cv::Point2d(v.still.truth.cell_centres[k])));
      worst_all = std::max(worst_all, worst / v.pitch);
      if (grid.by_blur_model) {
        ++by_model;
        worst_by_model = std::max(worst_by_model, worst / v.pitch);
        if (pass == 0) exposure.observe(assumed_s, grid.smear_factor);
      }
    }
    std::printf("exposure %.1f ms, assumed %.2f ms: %d smeared views, %d verified (%d by the smeared-sticker fit, %d "
                "with it first), worst cell %.3f pitch (fits %.3f); slow views by the fit %d; measured %.2f ms\n",
                real_exposure_ms, assumed_s * 1e3, smeared, tracked, by_model, model_first, worst_all, worst_by_model, slow_by_model,
                exposure.exposureS() * 1e3);
    EXPECT_GE(tracked, smeared - 1) << "pass " << pass;
    EXPECT_GE(by_model, smeared / 2) << "pass " << pass;
    EXPECT_LT(worst_by_model, 0.25) << "pass " << pass;
    EXPECT_EQ(slow_by_model, 0) << "pass " << pass << ": a smear under half a pitch is the lattice's";
    if (pass == 0) {
      EXPECT_EQ(model_first, 0) << "the assumed exposure must be too short for the fit to run first";
      EXPECT_NEAR(exposure.exposureS() * 1e3, real_exposure_ms, 0.15 * real_exposure_ms);
    } else {
      EXPECT_EQ(model_first, smeared);
      EXPECT_EQ(tracked, smeared);
      EXPECT_LT(worst_all, 0.25);
    }
  }
}

// The smeared-sticker fit takes whatever a prediction holds (an odometry jump, a degenerate view):
// NaN, infinite, huge or collapsed corners and smears, windows far outside the image. It must refuse
// them, not throw or hang.
TEST(GridFinder, SmearedFitRefusesBrokenPredictions) {
  const NodeModel model;
  const GridFinder finder(model, GridFinderParams());
  cv::Mat image(1024, 1280, CV_8UC1);
  cv::RNG rng(77);
  rng.fill(image, cv::RNG::UNIFORM, 0, 256);
  const float specials[] = {0.0f, -1e9f, 1e9f, std::numeric_limits<float>::quiet_NaN(),
                            std::numeric_limits<float>::infinity(), 640.0f, 641.0f};
  int refused = 0, cases = 0;
  for (int i = 0; i < 150; ++i) {
    GridPrediction p;
    auto value = [&](double lo, double hi) {
      return rng.uniform(0, 4) == 0 ? specials[rng.uniform(0, 7)] : static_cast<float>(rng.uniform(lo, hi));
    };
    const cv::Point2f centre(value(-200, 1500), value(-200, 1200));
    const float size = value(0, 400), turn = value(0, 7);
    for (int k = 0; k < 9; ++k)
      p.cells_px[k] = centre + cv::Point2f(size * 0.3f * ((k % 3) - 1) * std::cos(turn), size * 0.3f * ((k / 3) - 1));
    for (int k = 0; k < 4; ++k)
      p.corners_px[k] = centre + cv::Point2f(size * 0.5f * (k == 1 || k == 2 ? 1 : -1), size * 0.5f * (k >= 2 ? 1 : -1));
    if (rng.uniform(0, 5) == 0) p.corners_px[2] = p.corners_px[1];  // collapsed
    p.code_px = value(0, 60);
    p.blur_px = cv::Vec2d(value(-800, 800), value(-800, 800));
    p.search_radius_px = value(0, 2000);
    p.window = cv::Rect(static_cast<int>(rng.uniform(-5000, 5000)), static_cast<int>(rng.uniform(-5000, 5000)),
                        rng.uniform(0, 5000), rng.uniform(0, 5000));
    p.min_cells = rng.uniform(-3, 12);
    p.tilt_sigma_rad = value(0, 1);
    ++cases;
    ASSERT_NO_THROW({
      (void)finder.blurCallsForModel(p);
      refused += !finder.fitBlurred(image, p).found;
    }) << "case " << i;
  }
  std::printf("broken predictions: %d of %d refused\n", refused, cases);
  EXPECT_GE(refused, cases * 9 / 10) << "noise is no sticker";
}

TEST(Pipeline, GridAndOrientationThroughAFullTurnIn5DegreeSteps) {
  int found = 0, oriented = 0, oriented_right = 0, steps = 0;
  for (int deg = 0; deg < 360; deg += 5, ++steps) {
    const sim::StillRequest request = viewRequest(1.25, deg * kDeg, 1000 + deg);
    const sim::Still still = sim::renderStill(request);
    Pipeline pipeline(mapWith(request), cameraOf(still.calibrated), PipelineParams());
    const PipelineResult r = pipeline.process(still.image);
    if (!r.fix) continue;
    ++found;
    if (r.pose.oriented_by == OrientationSource::kAmbiguous) continue;
    ++oriented;
    // Oriented: the points come in the true cell order, each within 1.5 px of the truth.
    const double worst = maxPointError(r.pose, still.truth);
    EXPECT_LT(worst, 1.5) << "turned " << deg << " deg, oriented by " << orientationName(r.pose.oriented_by);
    if (worst < 1.5) ++oriented_right;
  }
  EXPECT_GE(found, steps - 2) << "grid found in " << found << " of " << steps << " turns";
  EXPECT_GE(oriented, steps * 9 / 10) << "oriented in " << oriented << " of " << steps;
  EXPECT_EQ(oriented_right, oriented);
}

TEST(Pipeline, FourCandidatesAreNinetyDegreeTurnsOfOneAnother) {
  const sim::StillRequest request = viewRequest(1.2, 33 * kDeg, 7);
  const sim::Still still = sim::renderStill(request);
  Pipeline pipeline(mapWith(request), cameraOf(still.calibrated), PipelineParams());
  const PipelineResult r = pipeline.process(still.image);
  ASSERT_TRUE(r.fix) << reasonName(r.reason);
  ASSERT_EQ(r.pose.camera_in_node.size(), 4u);
  const Pose turn = Pose::rotationZ(-M_PI / 2);
  for (int k = 0; k < 4; ++k) {
    const Pose& a = r.pose.camera_in_node[k];
    const Pose& b = r.pose.camera_in_node[(k + 1) % 4];
    const Pose expected = turn * a;
    EXPECT_LT(cv::norm(expected.translation - b.translation), 1e-9);
    EXPECT_LT(expected.angleTo(b), 1e-6);  // acos resolves ~1e-8 rad near 1
    EXPECT_NEAR(a.translation[2], b.translation[2], 1e-12);  // the same height above the node
    EXPECT_NEAR(std::hypot(a.translation[0], a.translation[1]), std::hypot(b.translation[0], b.translation[1]), 1e-9);
  }
  // In the map: node at the origin with yaw 0, so the map candidates equal the node ones.
  ASSERT_EQ(r.pose.camera_in_map.size(), r.pose.node_id >= 0 ? 4u : 0u);
  // The covariance is a real one: positive definite, millimetres to centimetres.
  const cv::Matx66d& cov = r.pose.covariance;
  cv::Mat eigen;
  cv::eigen(cv::Mat(cov), eigen);
  EXPECT_GT(eigen.at<double>(5), 0.0);
  EXPECT_GT(std::sqrt(cov(0, 0)), 1e-4);
  EXPECT_LT(std::sqrt(cov(0, 0)), 0.05);
}

TEST(Pipeline, OrientationFromCodeAndFromCornerMark) {
  int by_code = 0, by_corner = 0;
  for (int i = 0; i < 4; ++i) {
    // Close and sharp: codes decode.
    const sim::StillRequest request = viewRequest(1.0, (i * 90 + 20) * kDeg, 300 + i, 55);
    const sim::Still still = sim::renderStill(request);
    const NodeMap map = mapWith(request);
    const CameraModel camera = cameraOf(still.calibrated);
    NodeDetector detector(map.model(), NodeDetectorParams());
    CodeReader reader(map.model(), &map, CodeReaderParams());
    GridFinder grid_finder(map.model(), GridFinderParams());
  PoseEstimator estimator(map.model(), &map, PoseEstimatorParams());
    const NodeDetectorResult detection = detector.detect(still.image, camera);
    ASSERT_TRUE(detection.found) << reasonName(detection.reason);
    const NodeGrid grid = grid_finder.find(still.image, detection.roi, camera);
    ASSERT_TRUE(grid.found) << grid.detail;
    NodeRoi roi = detection.roi;
    roi.sharp = true;  // decode regardless of the gate: this test is about the orientation
    const CodeReadResult codes = reader.read(still.image, roi, &grid);
    const PoseResult with_codes = estimator.estimate(still.image, camera, grid, &codes);
    ASSERT_TRUE(with_codes.fix);
    if (!codes.acceptedPayloads().empty()) {
      ++by_code;
      EXPECT_EQ(with_codes.oriented_by, OrientationSource::kCode);
      EXPECT_LT(maxPointError(with_codes, still.truth), 1.5);
      if (with_codes.accepted_codes.size() >= 2) {  // min_codes_to_identify
        EXPECT_EQ(with_codes.node_id, kNodeId);
        EXPECT_EQ(with_codes.identified_by, IdentificationSource::kDecoded);
        EXPECT_EQ(with_codes.camera_in_map.size(), 4u);
      } else {
        EXPECT_EQ(with_codes.node_id, -1) << "one code alone identified the node";
      }
    }
    // Without codes: the corner mark.
    const PoseResult without = estimator.estimate(still.image, camera, grid, nullptr);
    ASSERT_TRUE(without.fix);
    EXPECT_EQ(without.node_id, -1);
    EXPECT_TRUE(without.camera_in_map.empty());
    if (without.oriented_by == OrientationSource::kCorner) {
      ++by_corner;
      EXPECT_LT(maxPointError(without, still.truth), 1.5);
      EXPECT_EQ(nearestCandidate(without, still.truth.camera_in_node, nullptr), 0);
    }
  }
  EXPECT_GE(by_code, 3) << "codes decoded in " << by_code << " of 4 close sharp views";
  EXPECT_EQ(by_corner, 4);
}

// A labelled grid (verified against a prediction) with one cell's centre pulled 12 px off, as a code half
// under a shoe gives: the pose drops that cell and comes from the other eight; a searched grid, whose
// cells the lattice names, does not (bad_geometry).
TEST(Pipeline, LabelledGridDropsItsWorstCell) {
  const sim::StillRequest request = viewRequest(1.2, 30 * kDeg, 321, 55);
  const sim::Still still = sim::renderStill(request);
  const NodeMap map = mapWith(request);
  const CameraModel camera = cameraOf(still.calibrated);
  NodeDetector detector(map.model(), NodeDetectorParams());
  GridFinder grid_finder(map.model(), GridFinderParams());
  PoseEstimator estimator(map.model(), &map, PoseEstimatorParams());
  const NodeDetectorResult detection = detector.detect(still.image, camera);
  ASSERT_TRUE(detection.found) << reasonName(detection.reason);
  NodeGrid grid = grid_finder.find(still.image, detection.roi, camera);
  ASSERT_TRUE(grid.found) << grid.detail;
  double clean_error = 0;
  const PoseResult clean = estimator.estimate(still.image, camera, grid, nullptr);
  ASSERT_TRUE(clean.fix);
  nearestCandidate(clean, still.truth.camera_in_node, &clean_error);
  // A labelled grid is in the node's own cell order (cell 0 the solid square); the search's lattice is in one
  // of the four turns of it, so put each point at the index of the true cell it lies on.
  NodeGrid searched_grid = grid;
  for (int k = 0; k < 9; ++k) {
    int nearest = 0;
    for (int c = 1; c < 9; ++c) {
      const auto gap = [&](int cell) {
        return cv::norm(cv::Vec2d(searched_grid.lattice_px[k].x, searched_grid.lattice_px[k].y) -
                        still.truth.cell_centres[cell]);
      };
      if (gap(c) < gap(nearest)) nearest = c;
    }
    grid.lattice_px[nearest] = searched_grid.lattice_px[k];
  }
  grid.lattice_px[5] += cv::Point2f(12.0f, -5.0f);
  const PoseResult searched = estimator.estimate(still.image, camera, grid, nullptr);
  EXPECT_FALSE(searched.fix);
  EXPECT_EQ(searched.reason, FailureReason::kBadGeometry);
  grid.labelled = true;
  grid.min_cells = 5;
  const PoseResult labelled = estimator.estimate(still.image, camera, grid, nullptr);
  ASSERT_TRUE(labelled.fix) << labelled.detail;
  EXPECT_FALSE(labelled.cells_used[5]);
  EXPECT_EQ(labelled.cellsUsed(), 8);
  double error = 0;
  nearestCandidate(labelled, still.truth.camera_in_node, &error);
  std::printf("[ measured ] camera position error: 9 clean cells %.2f mm, 8 after dropping the pulled one %.2f mm\n",
              1000 * clean_error, 1000 * error);
  EXPECT_LT(error, clean_error + 0.003);  // the still's calibration error is in both
  grid.min_cells = 9;  // none may go: the bad fit stands
  EXPECT_FALSE(estimator.estimate(still.image, camera, grid, nullptr).fix);

  // Pulled 4 px only, the fit's RMS stays under max_rms_px: with cell_outlier_ratio (opt-in) the cell's own
  // residual, over that many times the others' median, still drops it from a labelled grid, and the pose is
  // the clean one's; with the default, the RMS test alone keeps it.
  grid.lattice_px[5] -= cv::Point2f(12.0f, -5.0f);
  grid.lattice_px[5] += cv::Point2f(4.0f, 0.0f);
  grid.min_cells = 5;
  grid.labelled = false;
  const PoseResult kept = estimator.estimate(still.image, camera, grid, nullptr);
  ASSERT_TRUE(kept.fix) << "RMS " << kept.reprojection_error_px << " px";
  EXPECT_LT(kept.reprojection_error_px, PoseEstimatorParams().max_rms_px);
  double kept_error = 0;
  nearestCandidate(kept, still.truth.camera_in_node, &kept_error);
  grid.labelled = true;
  PoseEstimatorParams outlier_test;
  outlier_test.cell_outlier_ratio = 3.0;
  const PoseResult dropped = PoseEstimator(map.model(), &map, outlier_test).estimate(still.image, camera, grid, nullptr);
  ASSERT_TRUE(dropped.fix) << dropped.detail;
  EXPECT_FALSE(dropped.cells_used[5]);
  EXPECT_EQ(dropped.cellsUsed(), 8);
  double dropped_error = 0;
  nearestCandidate(dropped, still.truth.camera_in_node, &dropped_error);
  const PoseResult rms_kept = estimator.estimate(still.image, camera, grid, nullptr);
  ASSERT_TRUE(rms_kept.fix);
  EXPECT_EQ(rms_kept.cellsUsed(), 9) << "with the RMS test alone the pulled cell stays";
  std::printf("[ measured ] a cell pulled 4 px (RMS %.2f px): camera position error with it %.2f mm, after dropping it "
              "%.2f mm (clean %.2f mm)\n", kept.reprojection_error_px, 1000 * kept_error, 1000 * dropped_error,
              1000 * clean_error);
  EXPECT_LT(dropped_error, clean_error + 0.003);
  EXPECT_LT(dropped_error, kept_error);
}

// A labelled grid a pitch off: the lattice's cell 1 or 3 (or 4) on the true cell 0, its outer row or column
// on the paper margin and the floor past the sticker, as verification may place it on a node whose far row
// is cut or covered. The solid cell in a cell other than 0 refuses it (solid_cell_ratio); the true
// labelling passes, with cell 0 measured or not (covered). Near, far, oblique and smeared views.
TEST(Pipeline, LabelledGridAPitchOffIsRefusedByTheSolidCell) {
  PoseEstimatorParams off_params;
  off_params.solid_cell_ratio = 0.0;
  int views = 0, refused = 0, right_accepted = 0, covered_accepted = 0, accepted_without_check = 0;
  for (int i = 0; i < 24; ++i) {
    const double distance = 0.9 + 0.05 * (i % 12);
    sim::StillRequest request = viewRequest(distance, (i * 37 + 5) * kDeg, 4100 + i, i % 3 == 0 ? 35.0 : 50.0);
    if (i % 4 == 1) request.linear_velocity = {0.6, 0.3, 0.0};  // smeared over a few pixels
    const sim::Still still = sim::renderStill(request);
    if (!still.truth.whole) continue;
    ++views;
    const NodeMap map = mapWith(request);
    const CameraModel camera = cameraOf(still.calibrated);
    PoseEstimator estimator(map.model(), &map, PoseEstimatorParams());
    PoseEstimator unchecked(map.model(), &map, off_params);
    auto truthAt = [&](int row, int col) {  // a true cell centre, extrapolated a pitch beyond the node
      const auto& t = still.truth.cell_centres;
      const int r = std::clamp(row, 0, 2), c = std::clamp(col, 0, 2);
      cv::Vec2d p = t[3 * r + c];
      if (row < 0) p += t[c] - t[3 + c];
      if (col < 0) p += t[3 * r] - t[3 * r + 1];
      return cv::Point2f(static_cast<float>(p[0]), static_cast<float>(p[1]));
    };
    NodeGrid grid;
    grid.found = grid.labelled = true;
    grid.min_cells = 5;
    grid.code_px = still.truth.code_px;
    for (int k = 0; k < 9; ++k) grid.lattice_px[k] = truthAt(k / 3, k % 3);
    const PoseResult right = estimator.estimate(still.image, camera, grid, nullptr);
    right_accepted += right.fix;
    EXPECT_TRUE(right.fix) << "view " << i << ": " << right.detail;
    grid.cell_found[0] = false;  // cell 0 under a shoe: no evidence either way
    const PoseResult covered = estimator.estimate(still.image, camera, grid, nullptr);
    covered_accepted += covered.fix;
    EXPECT_TRUE(covered.fix) << "view " << i << ": " << covered.detail;
    const int shifts[3][2] = {{1, 0}, {0, 1}, {1, 1}};  // rows, columns: the solid cell lands in 3, 1, 4
    for (const auto& shift : shifts) {
      for (int k = 0; k < 9; ++k) {
        const int r = k / 3 - shift[0], c = k % 3 - shift[1];
        grid.lattice_px[k] = truthAt(r, c);
        grid.cell_found[k] = r >= 0 && c >= 0;  // the cells on true cells; the rest lie off the codes
      }
      // Also where the prediction would rule a pitch off out (the track itself a pitch off): a clean
      // solid square still refuses it.
      grid.pitch_off_outside_search = true;
      EXPECT_FALSE(estimator.estimate(still.image, camera, grid, nullptr).fix)
          << "view " << i << ", a pitch off by " << shift[0] << " row(s), " << shift[1] << " column(s), "
          << "the prediction ruling a pitch off out";
      grid.pitch_off_outside_search = false;
      const PoseResult off = estimator.estimate(still.image, camera, grid, nullptr);
      refused += !off.fix;
      EXPECT_FALSE(off.fix) << "view " << i << ", a pitch off by " << shift[0] << " row(s), " << shift[1]
                            << " column(s)";
      if (!off.fix) {
        EXPECT_EQ(off.reason, FailureReason::kNoGrid);
      }
      accepted_without_check += unchecked.estimate(still.image, camera, grid, nullptr).fix;
    }
    grid.cell_found.fill(true);
  }
  std::printf("[ measured ] %d views: true labelling accepted %d, with cell 0 covered %d; a pitch off refused %d of "
              "%d (accepted %d of them with solid_cell_ratio 0)\n",
              views, right_accepted, covered_accepted, refused, 3 * views, accepted_without_check);
  EXPECT_GE(views, 16);
  EXPECT_GT(accepted_without_check, 0) << "the check must be what refuses them";
}

// A pallet over cell 0 with one of its deck boards' dark gaps running across the paper between cells 0
// and 1 (or 3) and over half of that code (the occluded mixed walk at 14.2 s). That half-covered code is
// the darkest measured cell, yet no solid square: its darkness runs on into the gap. Where the prediction
// rules a lattice a pitch off out (pitch_off_outside_search), the true labelling, cell 0 unmeasured, must
// be accepted; the solid-cell check used to refuse it as a pitch off, and still does without that.
TEST(Pipeline, ABoardGapOverACodeIsNotTakenForTheSolidCell) {
  std::mt19937 rng(43);
  std::normal_distribution<double> grain(0.0, 6.0);
  int views = 0, accepted = 0, accepted_unconfined = 0;
  for (int i = 0; i < 16; ++i) {
    sim::StillRequest request = viewRequest(0.9 + 0.05 * (i % 8), (i * 41 + 7) * kDeg, 4300 + i, 50.0);
    if (i % 4 == 1) request.linear_velocity = {0.6, 0.3, 0.0};  // smeared over a few pixels
    const sim::Still still = sim::renderStill(request);
    if (!still.truth.whole) continue;
    ++views;
    const NodeMap map = mapWith(request);
    const CameraModel camera = cameraOf(still.calibrated);
    PoseEstimator estimator(map.model(), &map, PoseEstimatorParams());
    const auto& t = still.truth.cell_centres;
    // Lattice coordinates: cell k at (k % 3 - 1, k / 3 - 1) pitches; the gap runs along the rows (past
    // cell 1) or along the columns (past cell 3).
    const bool along_rows = i % 2 == 0;
    const cv::Point2d centre(t[4]), across = 0.5 * cv::Point2d(t[2] - t[0]), down = 0.5 * cv::Point2d(t[6] - t[0]);
    const cv::Point2d u = along_rows ? across : down, v = along_rows ? down : across;
    auto quad = [&](double u0, double u1, double v0, double v1) {
      std::vector<cv::Point> q;
      for (const auto& [a, b] : {std::pair{u0, v0}, {u1, v0}, {u1, v1}, {u0, v1}}) {
        const cv::Point2d p = centre + a * u + b * v;
        q.emplace_back(cvRound(p.x), cvRound(p.y));
      }
      return q;
    };
    cv::Mat image = still.image.clone();
    auto paint = [&](const std::vector<cv::Point>& q, double grey) {
      cv::Mat mask(image.size(), CV_8UC1, cv::Scalar(0));
      cv::fillConvexPoly(mask, q, cv::Scalar(255));
      for (int y = 0; y < image.rows; ++y)
        for (int x = 0; x < image.cols; ++x)
          if (mask.at<unsigned char>(y, x))
            image.at<unsigned char>(y, x) = cv::saturate_cast<unsigned char>(grey + grain(rng));
    };
    paint(quad(-4.0, -0.55, -4.0, -0.5), 95.0);  // the pallet's board over cell 0 and the corner past it
    paint(quad(-0.55, 0.1, -4.0, -0.75), 30.0);  // the gap between two boards, over half of the next code
    NodeGrid grid;
    grid.found = grid.labelled = true;
    grid.min_cells = 5;
    grid.code_px = still.truth.code_px;
    for (int k = 0; k < 9; ++k)
      grid.lattice_px[k] = cv::Point2f(static_cast<float>(t[k][0]), static_cast<float>(t[k][1]));
    grid.cell_found.fill(true);
    grid.cell_found[0] = false;  // under the board
    accepted_unconfined += estimator.estimate(image, camera, grid, nullptr).fix;
    grid.pitch_off_outside_search = true;
    const PoseResult pose = estimator.estimate(image, camera, grid, nullptr);
    accepted += pose.fix;
    EXPECT_TRUE(pose.fix) << "view " << i << ": " << pose.detail;
  }
  std::printf("[ measured ] %d views with a board gap over cell 1 or 3: the true labelling accepted in %d (in %d "
              "where the prediction does not rule a pitch off out)\n", views, accepted, accepted_unconfined);
  EXPECT_GE(views, 12);
  EXPECT_LT(accepted_unconfined, views / 2) << "if the check lets these through anyway, the test no longer tests";
}

TEST(Pipeline, CraftedMisreadsAreRefused) {
  const sim::StillRequest request = viewRequest(1.0, 200 * kDeg, 55, 55);
  const sim::Still still = sim::renderStill(request);
  const NodeMap map = mapWith(request);
  const CameraModel camera = cameraOf(still.calibrated);
  NodeDetector detector(map.model(), NodeDetectorParams());
  CodeReader reader(map.model(), &map, CodeReaderParams());
  GridFinder grid_finder(map.model(), GridFinderParams());
  PoseEstimator estimator(map.model(), &map, PoseEstimatorParams());
  const NodeDetectorResult detection = detector.detect(still.image, camera);
  ASSERT_TRUE(detection.found);
  const NodeGrid grid = grid_finder.find(still.image, detection.roi, camera);
  ASSERT_TRUE(grid.found);
  NodeRoi roi = detection.roi;
  roi.sharp = true;
  const CodeReadResult real = reader.read(still.image, roi, &grid);
  ASSERT_FALSE(real.acceptedPayloads().empty()) << "no code decoded at 1.0 m";
  const DecodedCode genuine = real.codes.front();

  // Payload checks on their own.
  long long id;
  int cell;
  EXPECT_EQ(CodeReader::checkPayload("12345", map.model(), &map, &id, &cell), "format");
  EXPECT_EQ(CodeReader::checkPayload("1234a5", map.model(), &map, &id, &cell), "format");
  EXPECT_EQ(CodeReader::checkPayload("123459", map.model(), &map, &id, &cell), "cell_index");
  EXPECT_EQ(CodeReader::checkPayload("999993", map.model(), &map, &id, &cell), "unknown_id");
  EXPECT_EQ(CodeReader::checkPayload("007773", map.model(), &map, &id, &cell), "");

  auto run = [&](std::vector<DecodedCode> codes) {
    CodeReadResult crafted;
    crafted.attempted = true;
    for (auto& c : codes) {
      c.refusal = CodeReader::checkPayload(c.payload, map.model(), &map, &c.node_id, &c.cell);
      c.accepted = c.refusal.empty();
    }
    crafted.node_id = CodeReader::resolveAgreement(&codes);
    crafted.codes = codes;
    return estimator.estimate(still.image, camera, grid, &crafted);
  };
  // (a) A well-formed payload of another node in the map, beside two genuine readings.
  DecodedCode other_node = genuine;
  other_node.payload = map.model().payload(777, genuine.cell);
  DecodedCode second = genuine;  // a second genuine reading of the same cell is no extra evidence...
  std::vector<DecodedCode> with_majority = real.codes;
  with_majority.push_back(other_node);
  PoseResult r = run(with_majority);
  ASSERT_TRUE(r.fix);
  for (const auto& c : r.accepted_codes) EXPECT_NE(c.node_id, 777);
  if (real.acceptedPayloads().size() >= 2) {
    EXPECT_EQ(r.node_id, kNodeId);
  } else {
    EXPECT_EQ(r.node_id, -1) << "one genuine against one misread: neither may identify the node";
  }
  // (a') The other node's payload alone, in the right cell: it passes every check a single code
  // can pass, so it orients but never identifies.
  r = run({other_node});
  ASSERT_TRUE(r.fix);
  EXPECT_EQ(r.node_id, -1);
  EXPECT_EQ(r.identified_by, IdentificationSource::kNone);
  EXPECT_TRUE(r.camera_in_map.empty());
  // (b) The other node's payload alone: disagreement is impossible, but its cell must fit its
  // position; give it a cell digit that does not match where it sits.
  DecodedCode wrong_cell = genuine;
  wrong_cell.payload = map.model().payload(kNodeId, genuine.cell == 8 ? 7 : genuine.cell + 1);
  r = run({wrong_cell});
  ASSERT_TRUE(r.fix);
  EXPECT_EQ(r.node_id, -1);
  ASSERT_EQ(r.refused_codes.size(), 1u);
  EXPECT_EQ(r.refused_codes[0].refusal, "geometry");
  EXPECT_NE(r.oriented_by, OrientationSource::kCode);
  // (c) An id that is not in the map.
  DecodedCode unknown = genuine;
  unknown.payload = map.model().payload(99999, genuine.cell);
  r = run({unknown});
  EXPECT_EQ(r.node_id, -1);
  ASSERT_EQ(r.refused_codes.size(), 1u);
  EXPECT_EQ(r.refused_codes[0].refusal, "unknown_id");
  // (d) A mirrored finder L (corners in the wrong handedness) does not fit the grid either.
  DecodedCode mirrored = genuine;
  std::swap(mirrored.corners[1], mirrored.corners[3]);
  r = run({mirrored});
  EXPECT_EQ(r.node_id, -1);
  ASSERT_EQ(r.refused_codes.size(), 1u);
  EXPECT_EQ(r.refused_codes[0].refusal, "geometry");
  (void)second;
}

TEST(Pipeline, DecodeBudgetIsHonoured) {
  const sim::StillRequest request = viewRequest(1.3, 10 * kDeg, 77);
  const sim::Still still = sim::renderStill(request);
  const NodeMap map = mapWith(request);
  for (double budget_ms : {2.0, 5.0, 10.0}) {
    CodeReaderParams params;
    params.decoder_backend = DecoderBackend::kLibdmtx;  // the budget inside one call is libdmtx's
    params.time_budget_ms = budget_ms;
    params.max_codes = 8;
    params.upscale_below_module_px = 20;  // a large, upscaled search area: the budget must stop it
    CodeReader reader(map.model(), &map, params);
    NodeRoi roi;
    roi.rect = cv::Rect(0, 0, still.image.cols, still.image.rows);
    roi.sharp = true;
    roi.sticker_px = 150;
    const auto start = std::chrono::steady_clock::now();
    const CodeReadResult r = reader.read(still.image, roi);
    const double elapsed = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
    EXPECT_TRUE(r.attempted);
    EXPECT_TRUE(r.timed_out) << "a whole 2x upscaled frame cannot be searched in " << budget_ms << " ms";
    // libdmtx checks its deadline between steps; one step on this image takes well under 4 ms
    // (the upscale itself is included in the elapsed time).
    EXPECT_LT(elapsed, budget_ms + 4.0 + 8.0) << "budget " << budget_ms << " ms";
    EXPECT_LT(r.times.back().ms, budget_ms + 4.0 + 8.0);
  }
}

TEST(Pipeline, FramesWithoutANodeGiveNoFixAndTheReason) {
  const sim::StillRequest base = viewRequest(1.3, 0, 1);
  const NodeMap map = mapWith(base);
  int tested = 0;
  for (int i = 0; i < 4; ++i) {
    sim::StillRequest request = base;
    // Looking at the floor 1.5 - 3 m away from the node.
    const sim::Pose view = sim::cameraViewingNode(1.3, 50 * kDeg, i * 1.3);
    request.camera_in_node = view;
    request.camera_in_node.t += cv::Vec3d(1.5 + 0.5 * i, -1.0 + 0.6 * i, 0);
    request.seed = 500 + i;
    const sim::Still still = sim::renderStill(request);
    ASSERT_FALSE(still.truth.has_node);
    Pipeline pipeline(map, cameraOf(still.calibrated), PipelineParams());
    const PipelineResult r = pipeline.process(still.image);
    EXPECT_FALSE(r.fix);
    EXPECT_TRUE(r.reason == FailureReason::kNoFeatures || r.reason == FailureReason::kTooFewFeatures ||
                r.reason == FailureReason::kNoGrid)
        << reasonName(r.reason);
    EXPECT_FALSE(r.detail.empty());
    EXPECT_TRUE(r.pose.camera_in_node.empty());
    ++tested;
  }
  EXPECT_EQ(tested, 4);
  // A uniform frame has no feature at all; a frame of the wrong size is a bad image.
  Pipeline pipeline(map, cameraOf(sim::CameraIntrinsics::referenceDevice()), PipelineParams());
  EXPECT_EQ(pipeline.process(cv::Mat(1024, 1280, CV_8U, cv::Scalar(90))).reason, FailureReason::kNoFeatures);
  EXPECT_EQ(pipeline.process(cv::Mat(480, 640, CV_8U, cv::Scalar(90))).reason, FailureReason::kBadImage);
}

TEST(Pipeline, DeterministicAndJsonShaped) {
  const sim::StillRequest request = viewRequest(1.2, 120 * kDeg, 9);
  const sim::Still still = sim::renderStill(request);
  Pipeline a(mapWith(request), cameraOf(still.calibrated), PipelineParams());
  Pipeline b(mapWith(request), cameraOf(still.calibrated), PipelineParams());
  const PipelineResult ra = a.process(still.image), rb = b.process(still.image);
  ASSERT_TRUE(ra.fix);
  for (int c = 0; c < 9; ++c) EXPECT_EQ(ra.pose.image_points[c], rb.pose.image_points[c]);
  EXPECT_EQ(ra.detection.roi.rect, rb.detection.roi.rect);
  const std::string json = detectionJson("x.png", ra);
  for (const char* key : {"\"image\"", "\"fix\": true", "\"reason\": \"\"", "\"node_id\"", "\"identified_by\"",
                          "\"orientation_by\"", "\"payloads\"", "\"rejected_payloads\"", "\"points\"",
                          "\"reprojection_error_px\"", "\"focus_measure\"", "\"sharp\"", "\"camera_in_node\"",
                          "\"camera_in_map\"", "\"times_ms\"", "\"total\""})
    EXPECT_NE(json.find(key), std::string::npos) << key << " missing in " << json;
  EXPECT_EQ(json.find('\n'), std::string::npos);
}

TEST(Pipeline, BlurredFramesSkipDecodingButStillGiveAPose) {
  int blurred = 0, fixes = 0;
  for (int i = 0; i < 6; ++i) {
    sim::StillRequest request = viewRequest(1.3, (i * 60 + 5) * kDeg, 900 + i);
    // About 8 px of motion blur (3 modules): far beyond what decodes.
    request.linear_velocity = {1.4 * std::cos(i * 1.1), 1.4 * std::sin(i * 1.1), 0.0};
    const sim::Still still = sim::renderStill(request);
    ASSERT_GT(still.truth.blur_px, 1.5 * still.truth.code_px / 10) << "not blurred enough to test this";
    Pipeline pipeline(mapWith(request), cameraOf(still.calibrated), PipelineParams());
    const PipelineResult r = pipeline.process(still.image);
    if (!r.detection.found) continue;
    if (!r.detection.roi.sharp) {
      ++blurred;
      EXPECT_FALSE(r.codes.attempted);
    }
    if (!r.fix) continue;
    ++fixes;
    double error = 0;
    nearestCandidate(r.pose, still.truth.camera_in_node, &error);
    EXPECT_LT(error, 0.05) << "view " << i;
  }
  EXPECT_GE(blurred, 5) << "the blur gate let heavily blurred frames through";
  EXPECT_GE(fixes, 5) << "poses on " << fixes << " of 6 blurred views";
}

TEST(Pipeline, FramesOfAWarehouseWalk) {
  // The simulator's frame renderer (warehouse floor, racks, lines, neighbouring nodes), walking
  // slowly along a row of nodes: every sharp whole node gives a fix near the truth with the right
  // id when decoded; frames with no node in view give no fix.
  const NodeModel model;
  sim::WarehouseOptions options;
  auto warehouse = std::make_shared<sim::Warehouse>(options, model, 11);
  const NodeMap surveyed = warehouse->surveyedMap();
  const sim::CameraIntrinsics optics = sim::CameraIntrinsics::referenceDevice();
  const CameraModel camera = cameraOf(sim::perturbCalibration(optics, sim::CalibrationError(), 11));
  sim::Renderer renderer(warehouse, optics);
  Pipeline pipeline(surveyed, camera, PipelineParams());
  const auto aisle = warehouse->aisleNodes();
  ASSERT_FALSE(aisle.empty());
  const GroundNode start = aisle[aisle.size() / 2];
  int sharp_whole = 0, fixes = 0, empty = 0;
  for (int f = 0; f < 24; ++f) {
    const cv::Vec3d eye(start.x - 0.6 + 0.05 * f, start.y + 0.05 * std::sin(f * 0.7), 1.0);
    const cv::Vec3d target = eye + cv::Vec3d(-1.0 / std::tan(50 * kDeg), 0.0, -1.0);
    const sim::Pose mid = sim::cameraLookingAt(eye, target, 0.02);
    const sim::ExposurePath path = sim::constantVelocityPath(mid, {0.15, 0, 0}, {0, 0, 0}, 0.003);
    const sim::RenderedFrame frame = renderer.render(path, sim::ImagingConditions(), 100 + f);
    const PipelineResult r = pipeline.process(frame.image);
    if (frame.nodes.empty()) {
      ++empty;
      EXPECT_FALSE(r.fix) << "frame " << f << ": a fix without a node in view";
      continue;
    }
    const sim::NodeInView& truth = frame.nodes.front();
    if (!truth.whole || truth.blur_px > 0.5 * truth.code_px / model.code_modules) continue;
    ++sharp_whole;
    if (!r.fix) {
      ADD_FAILURE() << "frame " << f << ": no fix on a sharp whole node: " << reasonName(r.reason) << " " << r.detail;
      continue;
    }
    ++fixes;
    double error = 0;
    nearestCandidate(r.pose, truth.camera_in_node, &error);
    EXPECT_LT(error, 0.03) << "frame " << f;
    if (r.pose.node_id >= 0) {
      EXPECT_EQ(r.pose.node_id, truth.id) << "frame " << f;
    }
  }
  EXPECT_GE(sharp_whole, 8) << "the walk saw too few sharp whole nodes to test anything";
  EXPECT_EQ(fixes, sharp_whole);
  (void)empty;
}

TEST(Pipeline, CovarianceIsHonest) {
  // Normalized estimation error squared of the 6-dof pose (position, small rotation in the node
  // frame) over sharp views at 1.0 - 1.5 m with the calibration off by 0.3 % / 1.5 px: its mean
  // must be near the dimension, 6 (a covariance 2x too small or too large fails; measured 5.0).
  std::vector<double> nees;
  for (int i = 0; i < 24; ++i) {
    const sim::StillRequest request = viewRequest(1.0 + 0.5 * (i % 3) / 2.0, (i * 47 + 11) * kDeg, 2000 + i,
                                                  45 + (i % 4) * 3);
    const sim::Still still = sim::renderStill(request);
    Pipeline pipeline(mapWith(request), cameraOf(still.calibrated), PipelineParams());
    const PipelineResult r = pipeline.process(still.image);
    if (!r.fix) continue;
    double error = 0;
    if (nearestCandidate(r.pose, still.truth.camera_in_node, &error) != 0) continue;  // orientation is scored elsewhere
    const Pose& estimate = r.pose.camera_in_node[0];
    const cv::Matx33d true_rotation = still.truth.camera_in_node.R;
    const cv::Matx33d delta = estimate.rotation * true_rotation.t();
    const cv::Vec6d e(estimate.translation[0] - still.truth.camera_in_node.t[0],
                      estimate.translation[1] - still.truth.camera_in_node.t[1],
                      estimate.translation[2] - still.truth.camera_in_node.t[2], 0.5 * (delta(2, 1) - delta(1, 2)),
                      0.5 * (delta(0, 2) - delta(2, 0)), 0.5 * (delta(1, 0) - delta(0, 1)));
    nees.push_back((e.t() * r.pose.covariance.inv(cv::DECOMP_SVD) * e)(0));
  }
  ASSERT_GE(nees.size(), 18u);
  double mean = 0;
  for (double v : nees) mean += v;
  mean /= nees.size();
  RecordProperty("nees_mean", std::to_string(mean));
  EXPECT_GT(mean, 3.0) << "covariance too pessimistic";
  EXPECT_LT(mean, 12.0) << "covariance too optimistic";
}
