// CodeMatcher: naming a node whose codes are too small to decode by matching them against the
// map's, and never naming a wrong one.
#include <gtest/gtest.h>

#include <random>
#include <set>

#include "ground_node_localization/code_matcher.h"
#include "ground_node_localization/code_reader.h"
#include "ground_node_localization/grid_finder.h"
#include "ground_node_localization/node_detector.h"
#include "ground_node_localization/pose_estimator.h"
#include "still_test_support.h"

using namespace ground_node_localization;
using namespace ground_node_localization::still_test;

namespace {

/// A map of `count` nodes with scattered 5-digit ids, `first` ones first (the rendered node, or
/// its near namesakes).
NodeMap mapOf(const std::vector<long long>& first, int count, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<long long> id_draw(1, 99999);
  std::set<long long> used(first.begin(), first.end());
  used.insert(kNodeId);
  std::vector<GroundNode> nodes;
  for (long long id : first) nodes.push_back(GroundNode{id, 1.2 * nodes.size(), -3.0, 0.0});
  while (static_cast<int>(nodes.size()) < count) {
    long long id;
    do id = id_draw(rng);
    while (!used.insert(id).second);
    const int i = static_cast<int>(nodes.size());
    nodes.push_back(GroundNode{id, 2.0 + 1.2 * (i % 20), 1.2 * (i / 20), 0.0});
  }
  return NodeMap("map", 0.0, NodeModel(), nodes);
}

/// Every id whose payloads share the first two of their three data codewords with kNodeId's
/// (1234x) or differ from it in one digit: the nearest a foreign sticker's payload can be.
std::vector<long long> namesakesOfTheRenderedNode() {
  std::vector<long long> ids;
  for (int d = 0; d <= 9; ++d)
    if (12340 + d != kNodeId) ids.push_back(12340 + d);
  for (long long id : {2345LL, 22345LL, 13345LL, 12445LL, 12355LL, 12335LL, 92345LL}) ids.push_back(id);
  return ids;
}

struct View {
  sim::Still still;
  NodeGrid grid;
};

/// A searched grid on a still of kNodeId seen by `optics`.
bool viewOf(const sim::StillRequest& request, View* view) {
  view->still = sim::renderStill(request);
  if (!view->still.truth.whole) return false;
  const NodeModel model;
  const CameraModel camera = cameraOf(view->still.calibrated);
  NodeDetector detector(model, NodeDetectorParams());
  GridFinder finder(model, GridFinderParams());
  const NodeDetectorResult detection = detector.detect(view->still.image, camera);
  if (!detection.found) return false;
  view->grid = finder.find(view->still.image, detection.roi, camera);
  return view->grid.found;
}

sim::StillRequest binnedCameraRequest(double distance_m, int i) {
  sim::StillRequest request = viewRequest(distance_m, (i * 60 + 17) * kDeg, 700 + i);
  request.optics = sim::CameraIntrinsics::referenceDevice(640, 512, 1200);
  request.linear_velocity = {0.25 * (i % 3), 0, 0};
  return request;
}

}  // namespace

TEST(CodeMatcher, NamesTheNodeOfABinnedCameraWhoseCodesDoNotDecode) {
  // 640 x 512 at f 1200 px: codes of 9 - 16 px (0.9 - 1.6 px per module), which no decoder reads.
  const NodeMap map = mapOf({kNodeId}, 300, 9);
  CodeMatcher matcher(map.model(), &map, CodeMatcherParams());
  CodeReader reader(map.model(), &map, CodeReaderParams());
  int views = 0, matched = 0;
  for (double distance : {1.0, 1.3, 1.7}) {
    for (int i = 0; i < 6; ++i) {
      View view;
      if (!viewOf(binnedCameraRequest(distance, i), &view)) continue;
      ++views;
      NodeRoi roi;
      roi.rect = cv::Rect(0, 0, view.still.image.cols, view.still.image.rows);
      roi.sharp = true;
      EXPECT_TRUE(reader.read(view.still.image, roi, &view.grid).acceptedPayloads().empty())
          << "a code decoded: this test wants codes too small for that";
      const CodeMatch m = matcher.match(view.still.image, view.grid);
      ASSERT_TRUE(m.attempted) << m.detail;
      EXPECT_EQ(m.node_id, kNodeId) << distance << " m, view " << i << ": " << m.detail;
      if (m.matched) {
        ++matched;
        EXPECT_EQ(m.node_id, kNodeId) << m.detail;
        EXPECT_GE(m.codes.size(), 6u) << m.detail;
        // Each matched code sits on its true cell (the turn is right).
        for (const MatchedCode& code : m.codes) {
          const cv::Vec2d truth = view.still.truth.cell_centres[static_cast<std::size_t>(code.cell)];
          EXPECT_LT(cv::norm(cv::Vec2d(code.centre.x, code.centre.y) - truth), 1.0) << "cell " << code.cell;
        }
      }
    }
  }
  EXPECT_GE(views, 9);
  // Measured: 15 of 17, at log-likelihood ratios of 120 (1.7 m) to 6000 (1.0 m) over the runner-up;
  // the two left are the smeared views at 1.7 m (0.5 m/s), refused at ratios of 38 and 48 with
  // misfits of 31 and 40: the isotropic blur model does not fit a smear.
  EXPECT_GE(matched * 10, views * 8);
}

TEST(CodeMatcher, NamesFarCodesOfTheReferenceDevice) {
  // The reference device at 1.0 - 2.2 m (codes of 32 down to 14 px), still and walking.
  const NodeMap map = mapOf({kNodeId}, 300, 9);
  CodeMatcher matcher(map.model(), &map, CodeMatcherParams());
  int views = 0, matched = 0;
  for (double distance : {1.0, 1.6, 2.2}) {
    for (int i = 0; i < 4; ++i) {
      sim::StillRequest request = viewRequest(distance, (i * 90 + 31) * kDeg, 800 + i);
      request.linear_velocity = {0.3 * (i % 2), 0, 0};
      View view;
      if (!viewOf(request, &view)) continue;
      ++views;
      const CodeMatch m = matcher.match(view.still.image, view.grid);
      EXPECT_EQ(m.node_id, kNodeId) << m.detail;
      if (m.matched) ++matched;
    }
  }
  EXPECT_GE(views, 10);
  EXPECT_EQ(matched, views);
}

TEST(CodeMatcher, NeverNamesANodeMissingFromTheMap) {
  // The rendered node is not in the map, but its nearest namesakes are: each shares all but one
  // digit of its payloads. Nothing may be matched, at any size of code.
  const NodeMap map = mapOf(namesakesOfTheRenderedNode(), 300, 9);
  CodeMatcher matcher(map.model(), &map, CodeMatcherParams());
  int views = 0;
  for (int camera = 0; camera < 2; ++camera)
    for (double distance : {1.0, 1.4, 1.8, 2.2}) {
      for (int i = 0; i < 4; ++i) {
        sim::StillRequest request = camera == 0 ? viewRequest(distance, (i * 90 + 31) * kDeg, 900 + i)
                                                : binnedCameraRequest(distance, i);
        View view;
        if (!viewOf(request, &view)) continue;
        ++views;
        const CodeMatch m = matcher.match(view.still.image, view.grid);
        EXPECT_FALSE(m.matched) << "camera " << camera << ", " << distance << " m: " << m.detail;
      }
    }
  EXPECT_GE(views, 20);
}

TEST(CodeMatcher, MatchedCodesIdentifyAndOrientThroughThePoseEstimator) {
  const NodeMap map = mapOf({kNodeId}, 300, 9);
  CodeReader reader(map.model(), &map, CodeReaderParams());
  PoseEstimator estimator(map.model(), &map, PoseEstimatorParams());
  int views = 0;
  for (int i = 0; i < 4; ++i) {
    View view;
    if (!viewOf(binnedCameraRequest(1.2, i), &view)) continue;
    ++views;
    NodeRoi roi;
    roi.rect = cv::Rect(0, 0, view.still.image.cols, view.still.image.rows);
    roi.sharp = true;
    // Not when the odometry can name the node: the matcher does not run.
    const CodeReadResult named_otherwise = reader.read(view.still.image, roi, &view.grid, false);
    EXPECT_FALSE(named_otherwise.match.attempted);
    EXPECT_EQ(named_otherwise.node_id, -1);
    const CodeReadResult codes = reader.read(view.still.image, roi, &view.grid, true);
    ASSERT_TRUE(codes.match.matched) << codes.match.detail;
    EXPECT_EQ(codes.node_id, kNodeId);
    for (const DecodedCode& c : codes.codes) EXPECT_TRUE(c.matched && c.accepted) << c.payload << " " << c.refusal;
    const CameraModel camera = cameraOf(view.still.calibrated);
    const PoseResult pose = estimator.estimate(view.still.image, camera, view.grid, &codes);
    ASSERT_TRUE(pose.fix) << pose.detail;
    EXPECT_EQ(pose.node_id, kNodeId);
    EXPECT_EQ(pose.identified_by, IdentificationSource::kDecoded);
    EXPECT_EQ(pose.oriented_by, OrientationSource::kCode);
    EXPECT_LT(maxPointError(pose, view.still.truth), 1.0);
  }
  EXPECT_GE(views, 3);
}

TEST(CodeMatcher, MatchesALargeMapNearTheTrackedNodeOnly) {
  // 4000 nodes, over max_candidates: not matched whole; near a tracked node (an unconfirmed start's),
  // the nodes within near_radius_m are.
  const NodeMap map = mapOf({kNodeId}, 4000, 9);
  CodeMatcher matcher(map.model(), &map, CodeMatcherParams());
  View view;
  ASSERT_TRUE(viewOf(binnedCameraRequest(1.0, 0), &view));
  const CodeMatch whole = matcher.match(view.still.image, view.grid);
  EXPECT_FALSE(whole.attempted);
  EXPECT_NE(whole.detail.find("max_candidates"), std::string::npos) << whole.detail;
  const CodeMatch near = matcher.match(view.still.image, view.grid, kNodeId);
  EXPECT_TRUE(near.matched) << near.detail;
  EXPECT_EQ(near.node_id, kNodeId);
  EXPECT_GT(near.candidates, 20);
  EXPECT_LT(near.candidates, 400);
}

TEST(CodeMatcher, RanksALargeMapAndStillNamesOnlyTheRightNode) {
  // 20000 nodes (a fifth of the 5-digit ids), max_candidates raised: ranked by soft decisions, 1024
  // (node, turn) scored exactly. The reference device's codes (1.6 - 3.2 px per module) are all matched;
  // the binned camera's at 1.3 m and more (1.0 - 1.2 px per module) rank the right node too low and
  // are refused by the misfit test, never matched wrong.
  CodeMatcherParams params;
  params.max_candidates = 20000;
  const NodeMap map = mapOf({kNodeId}, 20000, 11);
  std::vector<long long> namesakes = namesakesOfTheRenderedNode();
  const NodeMap foreign = mapOf(namesakes, 20000, 11);
  CodeMatcher matcher(map.model(), &map, params), foreign_matcher(foreign.model(), &foreign, params);
  int views = 0, matched = 0;
  for (int camera = 0; camera < 2; ++camera)
    for (double distance : {1.0, 1.3, 1.6}) {
      for (int i = 0; i < 3; ++i) {
        const sim::StillRequest request = camera == 0 ? viewRequest(distance, (i * 120 + 31) * kDeg, 950 + i)
                                                      : binnedCameraRequest(distance, 3 * i);
        View view;
        if (!viewOf(request, &view)) continue;
        ++views;
        const CodeMatch m = matcher.match(view.still.image, view.grid);
        if (m.matched) {
          ++matched;
          EXPECT_EQ(m.node_id, kNodeId) << m.detail;
        }
        if (camera == 0) EXPECT_TRUE(m.matched) << distance << " m: " << m.detail;
        const CodeMatch f = foreign_matcher.match(view.still.image, view.grid);
        EXPECT_FALSE(f.matched) << "camera " << camera << ", " << distance << " m: " << f.detail;
      }
    }
  EXPECT_GE(views, 12);
  EXPECT_GE(matched, 9);  // measured: the 9 of the reference device and the binned camera's 2 at 1.0 m
}

TEST(CodeMatcher, RunsOnlyWhereNothingElseNamesTheNode) {
  EXPECT_FALSE(identityNeedsCodes(""));  // tracked
  EXPECT_FALSE(identityNeedsCodes("verification_failed: no_grid (window)"));
  EXPECT_FALSE(identityNeedsCodes("no_node_in_view"));
  // No odometry at the frame: its fix could not restart the estimate. After a silence the estimate is
  // restarted by a node the codes name (Localizer: a frame inside the silence has no odometry).
  EXPECT_FALSE(identityNeedsCodes("odometry_missing"));
  EXPECT_TRUE(identityNeedsCodes("untrusted: odometry_silent"));
  EXPECT_TRUE(identityNeedsCodes("no_tracking_state"));
  EXPECT_TRUE(identityNeedsCodes("untrusted: reset"));
  EXPECT_TRUE(identityNeedsCodes("fix_too_old"));
  EXPECT_TRUE(identityNeedsCodes("track_lost"));
}

TEST(CodeMatcher, RefusesBadParametersAndMapsTooLarge) {
  CodeMatcherParams bad;
  bad.min_log_likelihood_ratio = 0;
  EXPECT_FALSE(bad.validate().empty());
  const NodeMap map = mapOf({kNodeId}, 50, 3);
  CodeMatcherParams small;
  small.max_candidates = 10;
  CodeMatcher matcher(map.model(), &map, small);
  View view;
  ASSERT_TRUE(viewOf(binnedCameraRequest(1.0, 0), &view));
  const CodeMatch m = matcher.match(view.still.image, view.grid);
  EXPECT_FALSE(m.attempted);
  EXPECT_FALSE(m.matched);
  // A broken grid (every cell on one point) or an empty image: refused, no exception.
  NodeGrid broken = view.grid;
  for (auto& p : broken.lattice_px) p = cv::Point2f(5, 5);
  CodeMatcher full(map.model(), &map, CodeMatcherParams());
  EXPECT_FALSE(full.match(view.still.image, broken).matched);
  EXPECT_FALSE(full.match(cv::Mat(), view.grid).matched);
  NodeGrid nan_grid = view.grid;
  nan_grid.lattice_px[4] = cv::Point2f(std::nanf(""), 3);
  EXPECT_FALSE(full.match(view.still.image, nan_grid).matched);
  NodeGrid far_grid = view.grid;
  for (auto& p : far_grid.lattice_px) p *= 1e7f;
  EXPECT_FALSE(full.match(view.still.image, far_grid).matched);
  NodeGrid tiny_grid = view.grid;  // all nine cells within a pixel: a degenerate homography
  for (int i = 0; i < 9; ++i) tiny_grid.lattice_px[i] = cv::Point2f(100 + 0.01f * (i % 3), 100 + 0.01f * (i / 3));
  EXPECT_FALSE(full.match(view.still.image, tiny_grid).matched);
  NodeGrid huge_grid = view.grid;  // a sticker larger than the frame
  for (int i = 0; i < 9; ++i) huge_grid.lattice_px[i] = cv::Point2f(-3000 + 3000.0f * (i % 3), -3000 + 3000.0f * (i / 3));
  EXPECT_FALSE(full.match(view.still.image, huge_grid).matched);
}
