// CodeReader's decoder backends on the simulator's sharp stills: the zxing-cpp backend
// (CodeReaderParams::decoder_backend = kZxing) reads the right payloads, its corners give the
// finder L the orientation the grid has (PoseEstimator's code-position check accepts them and
// orients the grid right), the full Pipeline identifies the node with it, and on the same stills
// and grids it decodes at least as many codes as libdmtx. Skipped in a build without zxing-cpp
// (then only the refusal of validate() is tested).
#include <cmath>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "ground_node_localization/code_reader.h"
#include "ground_node_localization/node_detector.h"
#include "ground_node_localization/pipeline.h"
#include "ground_node_localization/pose_estimator.h"
#include "ground_node_localization/sim/still.h"
#include "ground_node_localization/zxing_decoder.h"

#include "still_test_support.h"

using namespace ground_node_localization;
using namespace ground_node_localization::still_test;
namespace sim = ground_node_localization::sim;

namespace {

// Sharp stills at 1.0 - 1.3 m, turned through the full circle (every finder-L orientation).
sim::StillRequest still(int i) {
  sim::StillRequest request;
  request.node_in_map = GroundNode{kNodeId, 0.0, 0.0, 0.0};
  request.camera_in_node = sim::cameraViewingNode(1.0 + 0.1 * (i % 4), (50 + (i % 3) * 3) * kDeg, (i * 45 + 13) * kDeg,
                                                  0.02);
  request.seed = 4100 + i;
  return request;
}
constexpr int kStills = 8;

CodeReaderParams backend(DecoderBackend b, int max_codes) {
  CodeReaderParams p;
  p.decoder_backend = b;
  p.max_codes = max_codes;
  return p;
}

}  // namespace

TEST(CodeReaderBackends, DefaultIsZxingWhenBuiltAndZxingIsRefusedWithoutTheLibrary) {
  const CodeReaderParams defaults;
  EXPECT_EQ(defaults.decoder_backend, zxingAvailable() ? DecoderBackend::kZxing : DecoderBackend::kLibdmtx);
  EXPECT_EQ(defaults.zxing_module_px, 8.0);
  const NodeModel model;
  EXPECT_STREQ(CodeReader(model, nullptr, defaults).decoderName(), zxingAvailable() ? "zxing-cpp" : "libdmtx");
  CodeReaderParams bad = defaults;
  bad.decoder_backend = static_cast<DecoderBackend>(2);
  EXPECT_NE(bad.validate().find("decoder_backend"), std::string::npos);
  bad = defaults;
  bad.zxing_module_px = 1.0;
  EXPECT_NE(bad.validate().find("zxing_module_px"), std::string::npos);
  const CodeReaderParams zxing = backend(DecoderBackend::kZxing, 2);
  if (zxingAvailable()) {
    EXPECT_EQ(zxing.validate(), "");
    EXPECT_STREQ(CodeReader(model, nullptr, zxing).decoderName(), "zxing-cpp");
  } else {
    EXPECT_NE(zxing.validate().find("no zxing-cpp"), std::string::npos) << zxing.validate();
    EXPECT_THROW(CodeReader(model, nullptr, zxing), std::invalid_argument);
  }
}

TEST(CodeReaderBackends, ZxingReadsTheRightPayloadsWithTheRightFinderL) {
  if (!zxingAvailable()) GTEST_SKIP() << "built without zxing-cpp";
  int stills_with_codes = 0, codes_read = 0, identified = 0;
  int zxing_total = 0, dmtx_total = 0;
  for (int i = 0; i < kStills; ++i) {
    const sim::StillRequest request = still(i);
    const sim::Still s = sim::renderStill(request);
    ASSERT_TRUE(s.truth.whole);
    const NodeMap map = mapWith(request);
    const CameraModel camera = cameraOf(s.calibrated);
    NodeDetector detector(map.model(), NodeDetectorParams());
    GridFinder grid_finder(map.model(), GridFinderParams());
  PoseEstimator estimator(map.model(), &map, PoseEstimatorParams());
    const NodeDetectorResult detection = detector.detect(s.image, camera);
    ASSERT_TRUE(detection.found) << "still " << i << ": " << reasonName(detection.reason);
    const NodeGrid grid = grid_finder.find(s.image, detection.roi, camera);
    ASSERT_TRUE(grid.found) << "still " << i << ": " << grid.detail;
    NodeRoi roi = detection.roi;
    roi.sharp = true;  // decode regardless of the blur gate: this test is about the decoders
    // Every cell (max_codes 8), both backends on the same grid.
    CodeReader zxing(map.model(), &map, backend(DecoderBackend::kZxing, 8));
    CodeReader dmtx(map.model(), &map, backend(DecoderBackend::kLibdmtx, 8));
    const CodeReadResult z = zxing.read(s.image, roi, &grid);
    const CodeReadResult d = dmtx.read(s.image, roi, &grid);
    zxing_total += static_cast<int>(z.acceptedPayloads().size());
    dmtx_total += static_cast<int>(d.acceptedPayloads().size());
    // Node +x in the image (mean over the rows: cells 3r -> 3r+2).
    cv::Vec2d node_x(0, 0);
    for (int r = 0; r < 3; ++r) node_x += s.truth.cell_centres[3 * r + 2] - s.truth.cell_centres[3 * r];
    for (const DecodedCode& c : z.codes) {
      EXPECT_TRUE(c.accepted) << "still " << i << ": " << c.payload << " refused (" << c.refusal << ")";
      if (!c.accepted) continue;
      ++codes_read;
      ASSERT_GE(c.cell, 1);
      ASSERT_LE(c.cell, 8);
      EXPECT_EQ(c.payload, map.model().payload(kNodeId, c.cell)) << "still " << i;
      // In the cell its digit names...
      const double pitch = cv::norm(s.truth.cell_centres[4] - s.truth.cell_centres[3]);
      EXPECT_LT(cv::norm(cv::Vec2d(c.centre.x, c.centre.y) - s.truth.cell_centres[c.cell]), 0.25 * pitch)
          << "still " << i << " cell " << c.cell;
      // ... with its finder L turned like the node: corner 0 -> 1 along node +x, 0 -> 3 along node +y
      // (image rows run against +y: cells 6..8 -> 0..2).
      const cv::Vec2d code_x(c.corners[1].x - c.corners[0].x, c.corners[1].y - c.corners[0].y);
      const cv::Vec2d code_y(c.corners[3].x - c.corners[0].x, c.corners[3].y - c.corners[0].y);
      cv::Vec2d node_y(0, 0);
      for (int col = 0; col < 3; ++col) node_y += s.truth.cell_centres[col] - s.truth.cell_centres[6 + col];
      EXPECT_GT(code_x.dot(node_x) / (cv::norm(code_x) * cv::norm(node_x)), std::cos(20 * kDeg))
          << "still " << i << " cell " << c.cell << ": the L's bottom arm is not along node +x";
      EXPECT_GT(code_y.dot(node_y) / (cv::norm(code_y) * cv::norm(node_y)), std::cos(20 * kDeg))
          << "still " << i << " cell " << c.cell << ": the L's left arm is not along node +y";
    }
    if (z.acceptedPayloads().empty()) continue;
    ++stills_with_codes;
    // PoseEstimator's checks (cell position, finder-L orientation against the grid) accept every
    // zxing code and orient the grid right.
    const PoseResult pose = estimator.estimate(s.image, camera, grid, &z);
    ASSERT_TRUE(pose.fix) << "still " << i;
    EXPECT_TRUE(pose.refused_codes.empty()) << "still " << i << ": " << pose.refused_codes.front().payload << " refused ("
                                            << pose.refused_codes.front().refusal << ")";
    EXPECT_EQ(pose.oriented_by, OrientationSource::kCode) << "still " << i;
    EXPECT_LT(maxPointError(pose, s.truth), 1.5) << "still " << i << ": grid oriented wrong";
    if (pose.accepted_codes.size() >= 2) {
      ++identified;
      EXPECT_EQ(pose.node_id, kNodeId) << "still " << i;
      EXPECT_EQ(pose.identified_by, IdentificationSource::kDecoded);
    }
  }
  RecordProperty("zxing_codes", zxing_total);
  RecordProperty("libdmtx_codes", dmtx_total);
  std::printf("codes accepted on %d stills (every cell): zxing %d, libdmtx %d\n", kStills, zxing_total, dmtx_total);
  EXPECT_GE(stills_with_codes, kStills - 1);
  EXPECT_GE(identified, kStills - 1);
  EXPECT_GE(codes_read, 4 * kStills) << "zxing read " << codes_read << " codes on " << kStills << " sharp stills";
  EXPECT_GE(zxing_total, dmtx_total) << "zxing decoded fewer codes than libdmtx on the same stills and grids";
}

TEST(CodeReaderBackends, PipelineWithZxingGivesFixesWithTheRightNode) {
  if (!zxingAvailable()) GTEST_SKIP() << "built without zxing-cpp";
  PipelineParams params;
  params.reader.decoder_backend = DecoderBackend::kZxing;
  ASSERT_EQ(params.validate(), "");
  int fixes = 0, identified = 0, zxing_decoded = 0, dmtx_decoded = 0;
  for (int i = 0; i < kStills; ++i) {
    const sim::StillRequest request = still(i);
    const sim::Still s = sim::renderStill(request);
    const NodeMap map = mapWith(request);
    Pipeline zxing(map, cameraOf(s.calibrated), params);
    Pipeline dmtx(map, cameraOf(s.calibrated), PipelineParams());
    const PipelineResult r = zxing.process(s.image);
    const PipelineResult rd = dmtx.process(s.image);
    zxing_decoded += !r.codes.acceptedPayloads().empty();
    dmtx_decoded += !rd.codes.acceptedPayloads().empty();
    if (!r.fix) {
      ADD_FAILURE() << "still " << i << ": no fix with zxing: " << reasonName(r.reason) << " " << r.detail;
      continue;
    }
    ++fixes;
    EXPECT_LT(maxPointError(r.pose, s.truth), 1.5) << "still " << i;
    if (r.pose.node_id >= 0) {
      ++identified;
      EXPECT_EQ(r.pose.node_id, kNodeId) << "still " << i;
      EXPECT_EQ(r.pose.oriented_by, OrientationSource::kCode) << "still " << i;
      ASSERT_EQ(r.pose.camera_in_map.size(), 4u);
      EXPECT_LT(cv::norm(r.pose.camera_in_map[0].translation - s.truth.camera_in_map.t), 0.03) << "still " << i;
    }
  }
  EXPECT_EQ(fixes, kStills);
  EXPECT_GE(identified, kStills - 1) << "fixes identified with zxing: " << identified << " of " << kStills;
  EXPECT_GE(zxing_decoded, dmtx_decoded);
}
