// Simulator stills: geometry against an independent projection (OpenCV's), appearance of the
// sticker, libdmtx decoding, determinism, calibration and mount error amounts (plain gtest).
#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "ground_node_localization/sim/datamatrix.h"
#include "ground_node_localization/sim/still.h"

namespace sim = ground_node_localization::sim;

namespace {

constexpr double kDeg = M_PI / 180.0;

// A noiseless, sharp view of the node on a plain floor: for geometry checks.
sim::StillRequest plainRequest(double distance_m, double tilt_deg, double azimuth_deg) {
  sim::StillRequest request;
  request.camera_in_node = sim::cameraViewingNode(distance_m, tilt_deg * kDeg, azimuth_deg * kDeg);
  request.conditions.noise = false;
  request.conditions.optics_blur_px = 0.0;
  request.conditions.vignetting = 0.0;
  request.floor.concrete = request.floor.stains = request.floor.tyre_marks = request.floor.dust = false;
  request.floor.shadows = false;
  request.floor.sticker_wear = false;
  return request;
}

// OpenCV's projection of node-frame points with the true optics (independent of the simulator's).
std::vector<cv::Point2d> opencvProject(const sim::Still& still, const std::vector<cv::Point3d>& node_points) {
  const sim::Pose node_in_camera = still.truth.camera_in_node.inverse();
  cv::Matx33d rotation = node_in_camera.R;
  cv::Vec3d rvec;
  cv::Rodrigues(rotation, rvec);
  const sim::CameraIntrinsics& k = still.true_optics;
  const cv::Matx33d camera_matrix(k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1);
  std::vector<double> distortion(k.distortion.begin(), k.distortion.end());
  std::vector<cv::Point2d> pixels;
  cv::projectPoints(node_points, rvec, cv::Vec3d(node_in_camera.t), camera_matrix, distortion, pixels);
  return pixels;
}

double bilinear(const cv::Mat& image, cv::Point2d p) {
  cv::Mat patch;
  const cv::Point2f centre(static_cast<float>(p.x), static_cast<float>(p.y));
  cv::getRectSubPix(image, cv::Size(1, 1), centre, patch, CV_32F);
  return patch.at<float>(0, 0);
}

}  // namespace

TEST(SimStill, TruthMatchesOpenCvProjection) {
  const sim::Still still = sim::renderStill(plainRequest(1.3, 50, 20));
  ASSERT_TRUE(still.truth.has_node);
  ASSERT_TRUE(still.truth.whole);
  ground_node_localization::NodeModel model;
  std::vector<cv::Point3d> centres;
  for (int cell = 0; cell < 9; ++cell) centres.emplace_back(model.cellCentre(cell)[0], model.cellCentre(cell)[1], 0.0);
  const std::vector<cv::Point2d> expected = opencvProject(still, centres);
  for (int cell = 0; cell < 9; ++cell) {
    EXPECT_NEAR(still.truth.cell_centres[cell][0], expected[cell].x, 0.01) << "cell " << cell;
    EXPECT_NEAR(still.truth.cell_centres[cell][1], expected[cell].y, 0.01) << "cell " << cell;
  }
}

TEST(SimStill, StickerEdgesLandWhereTheProjectionPutsThem) {
  const sim::Still still = sim::renderStill(plainRequest(1.3, 50, 20));
  const double hs = 0.05;
  // Along the sticker's four edges: the 50 % level between floor and paper, found on a line
  // across the edge, must sit where OpenCV projects the edge (sub-pixel: anti-aliased render).
  double worst = 0;
  for (int edge = 0; edge < 4; ++edge) {
    for (double along : {-0.03, 0.0, 0.03}) {
      cv::Point3d on, normal;
      switch (edge) {
        case 0: on = {along, -hs, 0}, normal = {0, -1, 0}; break;
        case 1: on = {hs, along, 0}, normal = {1, 0, 0}; break;
        case 2: on = {along, hs, 0}, normal = {0, 1, 0}; break;
        default: on = {-hs, along, 0}, normal = {-1, 0, 0}; break;
      }
      const auto px = opencvProject(still, {on, on + 0.004 * normal, on - 0.004 * normal});
      const cv::Point2d outside = px[1], inside = px[2];
      const double floor_level = bilinear(still.image, outside), paper_level = bilinear(still.image, inside);
      ASSERT_GT(paper_level - floor_level, 60) << "edge " << edge;
      // Walk from inside to outside in fine steps, find the 50 % crossing.
      const int steps = 400;
      double crossing = -1;
      double previous = paper_level;
      for (int s = 1; s <= steps; ++s) {
        const double f = static_cast<double>(s) / steps;
        const double value = bilinear(still.image, inside + f * (outside - inside));
        const double half = 0.5 * (floor_level + paper_level);
        if (previous >= half && value < half) {
          crossing = (s - 1 + (previous - half) / (previous - value)) / steps;
          break;
        }
        previous = value;
      }
      ASSERT_GE(crossing, 0) << "edge " << edge;
      const double offset_px = (crossing - 0.5) * cv::norm(outside - inside);
      worst = std::max(worst, std::abs(offset_px));
    }
  }
  EXPECT_LT(worst, 0.35) << "sticker edge off its projection by " << worst << " px";
  RecordProperty("worst_edge_offset_px", std::to_string(worst));
}

TEST(SimStill, SolidCellIsDarkAndPaperIsWhite) {
  const sim::Still still = sim::renderStill(plainRequest(1.2, 55, -30));
  ground_node_localization::NodeModel model;
  const auto px = opencvProject(still, {{-0.030, 0.030, 0}, {-0.015, 0.0, 0}, {0.0, 0.015, 0}, {0.0, 0.0, 0}});
  const double solid = bilinear(still.image, px[0]);
  const double paper_a = bilinear(still.image, px[1]);  // between cells 3 and 4
  const double paper_b = bilinear(still.image, px[2]);  // between cells 1 and 4
  EXPECT_LT(solid, 30);
  EXPECT_GT(paper_a, 170);
  EXPECT_GT(paper_b, 170);
  // The solid cell is uniform; a code cell is not.
  const auto centre = [&](int cell) {
    return cv::Point2d(still.truth.cell_centres[cell][0], still.truth.cell_centres[cell][1]);
  };
  cv::Mat mean, sd;
  const cv::Rect solid_box(cv::Point(centre(0)) - cv::Point(5, 5), cv::Size(11, 11));
  cv::meanStdDev(still.image(solid_box), mean, sd);
  const double solid_sd = sd.at<double>(0);
  const cv::Rect code_box(cv::Point(centre(4)) - cv::Point(5, 5), cv::Size(11, 11));
  cv::meanStdDev(still.image(code_box), mean, sd);
  EXPECT_LT(solid_sd, 3.0);
  EXPECT_GT(sd.at<double>(0), 30.0);
}

TEST(SimStill, RotationFollowsTheNodeAxisInTheImage) {
  // Looking along the node's +x (azimuth 0): +x points up the image (-v): r = 1. Each 90 deg of
  // azimuth turns the node axis by 90 deg in the image.
  const int expected[4] = {1, 0, 3, 2};
  for (int k = 0; k < 4; ++k) {
    sim::StillRequest request = plainRequest(1.3, 50, 90.0 * k + 10.0);
    request.floor.lines = false;
    const sim::Still still = sim::renderStill(request);
    ASSERT_TRUE(still.truth.whole);
    EXPECT_EQ(still.truth.rotation, expected[k]) << "azimuth " << 90 * k + 10;
    // Check against the cell centres: cell 5 lies on +x from cell 4.
    const double du = still.truth.cell_centres[5][0] - still.truth.cell_centres[4][0];
    const double dv = still.truth.cell_centres[5][1] - still.truth.cell_centres[4][1];
    const int from_points = static_cast<int>(std::lround(std::atan2(-dv, du) / (M_PI / 2))) & 3;
    EXPECT_EQ(from_points, expected[k]);
  }
}

TEST(SimStill, CodeSizeIsTheProjectedCodeSide) {
  const sim::Still still = sim::renderStill(plainRequest(1.3, 50, 0));
  // Looking straight along an axis at the centre: width ~ f * 15 mm / 1.3 m, height foreshortened.
  const double width_px = still.true_optics.fx * 0.015 / 1.3;
  const double height_px = width_px * std::sin(50 * kDeg);
  EXPECT_NEAR(still.truth.code_px, 0.5 * (width_px + height_px), 0.05 * width_px);
  EXPECT_GT(still.truth.code_px, 15);
  EXPECT_LT(still.truth.code_px, 35);
}

TEST(SimStill, BlurIsTheNodeCentreTravel) {
  sim::StillRequest request = plainRequest(1.3, 50, 0);
  request.linear_velocity = {1.5, 0.3, 0.0};
  request.conditions.exposure_ms = 4.0;
  const sim::Still still = sim::renderStill(request);
  // Independent: project the node origin from the camera at exposure start and end.
  const double dt = 0.5 * request.conditions.exposure_ms * 1e-3;
  sim::Still at_start = still, at_end = still;
  at_start.truth.camera_in_node.t -= request.linear_velocity * dt;
  at_end.truth.camera_in_node.t += request.linear_velocity * dt;
  const cv::Point2d a = opencvProject(at_start, {{0, 0, 0}})[0], b = opencvProject(at_end, {{0, 0, 0}})[0];
  EXPECT_NEAR(still.truth.blur_px, cv::norm(a - b), 0.02 * cv::norm(a - b));
  EXPECT_GT(still.truth.blur_px, 5.0);
  EXPECT_GT(still.sub_exposures, 3);
  // The blurred image is measurably less sharp than the still one.
  const sim::Still sharp = sim::renderStill(plainRequest(1.3, 50, 0));
  const auto sharpness = [](const sim::Still& s) {
    cv::Mat laplacian;
    const cv::Point middle(s.truth.cell_centres[4][0], s.truth.cell_centres[4][1]);
    const cv::Rect roi(middle - cv::Point(60, 60), cv::Size(121, 121));
    cv::Laplacian(s.image(roi), laplacian, CV_64F);
    cv::Mat mean, sd;
    cv::meanStdDev(laplacian, mean, sd);
    return sd.at<double>(0);
  };
  EXPECT_LT(sharpness(still), 0.6 * sharpness(sharp));
}

TEST(SimStill, SmallModulesAreAntiAliasedLikeASupersampledRender) {
  // The same view rendered 4x larger and area-averaged down is the reference for what a pixel
  // integrates; a point-sampled (aliased) render of 1.4 px modules would miss it by far more.
  sim::StillRequest small = plainRequest(1.9, 40, 25);
  small.optics.width = 320, small.optics.height = 256;
  small.optics.fx = small.optics.fy = 600;
  small.optics.cx = 160.3, small.optics.cy = 127.2;
  sim::StillRequest large = small;
  large.optics.width = 1280, large.optics.height = 1024;
  large.optics.fx = large.optics.fy = 2400;
  large.optics.cx = (160.3 + 0.5) * 4 - 0.5, large.optics.cy = (127.2 + 0.5) * 4 - 0.5;
  const sim::Still a = sim::renderStill(small), b = sim::renderStill(large);
  ASSERT_TRUE(a.truth.whole);
  EXPECT_LT(a.truth.code_px, 4.0);  // modules well under a pixel: the hard case for aliasing
  EXPECT_NEAR(b.truth.code_px, 4 * a.truth.code_px, 0.05 * b.truth.code_px);
  cv::Mat reference;
  cv::resize(b.image, reference, a.image.size(), 0, 0, cv::INTER_AREA);
  double u0 = 1e9, v0 = 1e9, u1 = -1e9, v1 = -1e9;
  for (const cv::Vec2d& c : a.truth.sticker_corners)
    u0 = std::min(u0, c[0]), v0 = std::min(v0, c[1]), u1 = std::max(u1, c[0]), v1 = std::max(v1, c[1]);
  const cv::Rect roi(cv::Point(u0 - 3, v0 - 3), cv::Point(u1 + 4, v1 + 4));
  cv::Mat difference;
  cv::absdiff(a.image(roi), reference(roi), difference);
  const double mean_difference = cv::mean(difference)[0];
  EXPECT_LT(mean_difference, 5.0);
  // Seen through the default lens blur (0.7 px): aliasing would leave spurious patterns here;
  // the renderer's own resampling softness (about half a pixel) does not.
  cv::Mat blurred_a, blurred_reference;
  cv::GaussianBlur(a.image(roi), blurred_a, cv::Size(0, 0), 0.7);
  cv::GaussianBlur(reference(roi), blurred_reference, cv::Size(0, 0), 0.7);
  cv::absdiff(blurred_a, blurred_reference, difference);
  double max_difference = 0;
  cv::minMaxLoc(difference, nullptr, &max_difference);
  EXPECT_LT(cv::mean(difference)[0], 2.5);
  EXPECT_LT(max_difference, 25.0);
  RecordProperty("mean_difference_dn", std::to_string(mean_difference));
  RecordProperty("max_blurred_difference_dn", std::to_string(max_difference));
}

TEST(SimStill, SensorNoiseIsShotPlusReadNoiseThroughTheGain) {
  // A plain floor away from the node: every pixel sees the same radiance, so the spread is the
  // sensor's: sqrt(electrons + read^2) * gain / (electrons per DN), plus 1/12 DN^2 of rounding.
  sim::StillRequest request = plainRequest(1.3, 50, 0);
  request.floor.lines = false;
  request.camera_in_node = sim::cameraLookingAt({-5, 0, 1}, {-4, 0, 0});
  request.conditions.noise = true;
  request.conditions.illuminance_lux = 160;
  request.conditions.exposure_ms = 10;
  const sim::Still still = sim::renderStill(request);
  EXPECT_FALSE(still.truth.has_node);
  const cv::Rect centre(540, 412, 200, 200);
  cv::Mat mean, sd;
  cv::meanStdDev(still.image(centre), mean, sd);
  const sim::ImagingConditions& c = request.conditions;
  const double gain = sim::autoGain(c);
  const double electrons = request.floor.base_albedo * c.illuminance_lux * c.exposure_ms * c.electrons_per_lux_ms;
  const double expected_mean = electrons * gain / c.electrons_per_dn + c.black_level_dn;
  const double noise_electrons = std::sqrt(electrons + c.read_noise_electrons * c.read_noise_electrons);
  const double expected_sd = std::sqrt(std::pow(noise_electrons * gain / c.electrons_per_dn, 2) + 1.0 / 12);
  EXPECT_NEAR(mean.at<double>(0), expected_mean, 0.02 * expected_mean);
  EXPECT_NEAR(sd.at<double>(0), expected_sd, 0.05 * expected_sd);
  EXPECT_GT(gain, 5.0);  // 160 lux: high gain
}

TEST(SimStill, EncoderPrintsTheFinderAlongLeftAndBottom) {
  const std::vector<std::uint8_t> modules = ground_node_localization::encodeDataMatrix("123451", 10);
  ASSERT_EQ(modules.size(), 100u);
  for (int k = 0; k < 10; ++k) {
    EXPECT_EQ(modules[k * 10 + 0], 1) << "left column, row " << k;
    EXPECT_EQ(modules[9 * 10 + k], 1) << "bottom row, column " << k;
    EXPECT_EQ(modules[0 * 10 + k], (k % 2 == 0) ? 1 : 0) << "top timing, column " << k;
    EXPECT_EQ(modules[k * 10 + 9], (k % 2 == 1) ? 1 : 0) << "right timing, row " << k;
  }
  EXPECT_THROW(ground_node_localization::encodeDataMatrix("123456789012345", 10), std::runtime_error);
}

TEST(SimStill, SharpCloseCodeDecodesWithLibdmtx) {
  sim::StillRequest request;  // full appearance: texture, wear, noise, lens blur
  request.camera_in_node = sim::cameraViewingNode(1.05, 60 * kDeg, 30 * kDeg);
  request.node_in_map = {4711, 2.0, 3.0, 0.3};
  const sim::Still still = sim::renderStill(request);
  ASSERT_TRUE(still.truth.whole);
  double u0 = 1e9, v0 = 1e9, u1 = -1e9, v1 = -1e9;
  for (const cv::Vec2d& c : still.truth.sticker_corners)
    u0 = std::min(u0, c[0]), v0 = std::min(v0, c[1]), u1 = std::max(u1, c[0]), v1 = std::max(v1, c[1]);
  const cv::Rect roi = cv::Rect(cv::Point(u0 - 10, v0 - 10), cv::Point(u1 + 10, v1 + 10)) & cv::Rect(0, 0, 1280, 1024);
  const std::vector<std::string> payloads = sim::decodeDataMatrix(still.image(roi).clone(), 2000, 3);
  ASSERT_FALSE(payloads.empty()) << "code_px " << still.truth.code_px;
  int correct = 0;
  for (const std::string& p : payloads)
    correct += (p.size() == 6 && p.substr(0, 5) == "04711" && p[5] >= '1' && p[5] <= '8') ? 1 : 0;
  EXPECT_GE(correct, 1);
}

TEST(SimStill, SameSeedSameBytesOtherSeedOtherBytes) {
  sim::StillRequest request;
  request.camera_in_node = sim::cameraViewingNode(1.4, 45 * kDeg, 100 * kDeg);
  request.linear_velocity = {0.5, 0, 0};
  request.neighbour_spacing_m = 1.2;
  request.seed = 99;
  const sim::Still a = sim::renderStill(request), b = sim::renderStill(request);
  ASSERT_EQ(a.image.size(), b.image.size());
  EXPECT_EQ(cv::norm(a.image, b.image, cv::NORM_INF), 0.0);
  request.seed = 100;
  const sim::Still c = sim::renderStill(request);
  EXPECT_GT(cv::norm(a.image, c.image, cv::NORM_L1) / a.image.total(), 1.0);
}

TEST(SimStill, CalibrationDiffersByTheConfiguredAmounts) {
  const sim::CameraIntrinsics truth = sim::CameraIntrinsics::referenceDevice();
  sim::CalibrationError error;
  error.focal_relative = 0.004;
  error.principal_point_px = 1.7;
  error.distortion = 0.003;
  for (std::uint64_t seed = 1; seed <= 20; ++seed) {
    const sim::CameraIntrinsics cal = sim::perturbCalibration(truth, error, seed);
    EXPECT_NEAR(std::abs(cal.fx / truth.fx - 1), 0.004, 1e-12);
    EXPECT_NEAR(std::abs(cal.fy / truth.fy - 1), 0.004, 1e-12);
    EXPECT_NEAR(std::hypot(cal.cx - truth.cx, cal.cy - truth.cy), 1.7, 1e-9);
    EXPECT_NEAR(std::abs(cal.distortion[0] - truth.distortion[0]), 0.003, 1e-12);
    EXPECT_NEAR(std::abs(cal.distortion[1] - truth.distortion[1]), 0.003, 1e-12);
  }
  const sim::CameraIntrinsics exact = sim::perturbCalibration(truth, {0.0, 0.0, 0.0}, 5);
  EXPECT_EQ(exact.fx, truth.fx);
  EXPECT_EQ(exact.cx, truth.cx);
  EXPECT_EQ(exact.distortion, truth.distortion);
  // The still API hands out the same kind of calibration.
  sim::StillRequest request = plainRequest(1.3, 50, 0);
  request.calibration_error = error;
  const sim::Still still = sim::renderStill(request);
  EXPECT_NEAR(std::abs(still.calibrated.fx / still.true_optics.fx - 1), 0.004, 1e-12);
}

TEST(SimStill, MountDiffersByTheConfiguredAmounts) {
  const sim::Pose truth = sim::Pose::fromXyzRpy(-0.06, 0.0, 0.0, 0.1, -2.0, 0.3);
  for (std::uint64_t seed = 1; seed <= 20; ++seed) {
    const sim::Pose off = sim::perturbPose(truth, 0.005, 0.3 * kDeg, seed);
    EXPECT_NEAR(cv::norm(off.t - truth.t), 0.005, 1e-12);
    EXPECT_NEAR(sim::rotationAngle(off.R, truth.R), 0.3 * kDeg, 1e-9);
  }
  const sim::Pose same = sim::perturbPose(truth, 0.0, 0.0, 3);
  EXPECT_EQ(cv::norm(same.t - truth.t), 0.0);
  EXPECT_LT(sim::rotationAngle(same.R, truth.R), 1e-12);
}
