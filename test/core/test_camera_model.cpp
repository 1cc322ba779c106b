// CameraModel: camera_info validation, point undistortion / distortion, the camera.yaml format.
#include <cstdio>
#include <fstream>

#include <gtest/gtest.h>

#include "ground_node_localization/camera_model.h"

using namespace ground_node_localization;

namespace {

CameraCalibration referenceCalibration() {
  CameraCalibration c;
  c.width = 1280;
  c.height = 1024;
  c.distortion_model = "plumb_bob";
  c.D = {-0.08, 0.06, 0.0004, -0.0003, 0.0};
  c.K = {2400, 0, 641.2, 0, 2405, 509.8, 0, 0, 1};
  c.P = {2400, 0, 641.2, 0, 0, 2405, 509.8, 0, 0, 0, 1, 0};
  return c;
}

}  // namespace

TEST(CameraModel, RejectsZeroAndInconsistentCalibrations) {
  EXPECT_EQ(referenceCalibration().validationError(), "");
  CameraCalibration zero = referenceCalibration();
  zero.K.fill(0);
  EXPECT_NE(zero.validationError().find("focal length"), std::string::npos) << zero.validationError();
  CameraCalibration wrong_count = referenceCalibration();
  wrong_count.D.resize(4);
  EXPECT_NE(wrong_count.validationError().find("5 distortion coefficients"), std::string::npos);
  CameraCalibration rational = referenceCalibration();
  rational.distortion_model = "rational_polynomial";
  EXPECT_NE(rational.validationError(), "");
  rational.D = {-0.08, 0.06, 0.0004, -0.0003, 0.0, 0.01, 0.0, 0.0};
  EXPECT_EQ(rational.validationError(), "");
  CameraCalibration unknown = referenceCalibration();
  unknown.distortion_model = "fisheye";
  EXPECT_NE(unknown.validationError().find("fisheye"), std::string::npos);
  CameraCalibration outside = referenceCalibration();
  outside.K[2] = 5000;
  EXPECT_NE(outside.validationError().find("principal point"), std::string::npos);
  CameraModel model;
  std::string error;
  EXPECT_FALSE(CameraModel::create(zero, &model, &error));
  EXPECT_FALSE(model.valid());
  EXPECT_THROW(CameraModel{zero}, std::invalid_argument);
}

TEST(CameraModel, UndistortInvertsDistortForBothModels) {
  for (const char* name : {"plumb_bob", "rational_polynomial"}) {
    CameraCalibration c = referenceCalibration();
    c.distortion_model = name;
    if (c.distortion_model == "rational_polynomial") c.D = {-0.1, 0.08, 0.0004, -0.0003, 0.01, 0.02, -0.01, 0.005};
    const CameraModel camera(c);
    std::vector<cv::Point2d> raw;
    for (double u : {0.0, 300.0, 640.0, 1279.0})
      for (double v : {0.0, 512.0, 1023.0}) raw.emplace_back(u, v);
    const auto normalized = camera.undistortToNormalized(raw);
    const auto back = camera.distortNormalized(normalized);
    for (std::size_t i = 0; i < raw.size(); ++i) EXPECT_LT(cv::norm(back[i] - raw[i]), 1e-3) << name << " point " << i;
    // Projecting a point on the ray of a pixel gives that pixel.
    Pose identity;
    const cv::Vec3d ray = camera.ray(raw[4]);
    const auto projected = camera.project({cv::Point3d(ray[0] * 2, ray[1] * 2, ray[2] * 2)}, identity);
    EXPECT_LT(cv::norm(projected[0] - raw[4]), 1e-3);
  }
}

TEST(CameraModel, CameraYamlRoundTripAndErrors) {
  const CameraCalibration c = referenceCalibration();
  const std::string path = testing::TempDir() + "/gnl_camera.yaml";
  {
    std::ofstream out(path);
    out << cameraCalibrationToYaml(c);
  }
  const CameraCalibration loaded = loadCameraCalibrationYaml(path);
  EXPECT_EQ(loaded.width, 1280);
  EXPECT_EQ(loaded.distortion_model, "plumb_bob");
  for (int i = 0; i < 9; ++i) EXPECT_DOUBLE_EQ(loaded.K[i], c.K[i]);
  for (int i = 0; i < 5; ++i) EXPECT_DOUBLE_EQ(loaded.D[i], c.D[i]);
  EXPECT_THROW(loadCameraCalibrationYaml(path + ".missing"), std::runtime_error);
  {
    std::ofstream out(path);
    out << "image_width: 1280\nimage_height: 1024\ncamera_matrix: {rows: 3, cols: 3, data: [0,0,0,0,0,0,0,0,1]}\n"
           "distortion_model: plumb_bob\ndistortion_coefficients: {rows: 1, cols: 5, data: [0,0,0,0,0]}\n";
  }
  try {
    loadCameraCalibrationYaml(path);
    FAIL() << "a zero calibration loaded";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("focal length"), std::string::npos) << e.what();
  }
  std::remove(path.c_str());
}

// --- Issue 11: absurd calibrations are refused with what to fix ------------------------------------

namespace {
CameraCalibration pinhole(int width, int height, double f) {
  CameraCalibration c;
  c.width = width;
  c.height = height;
  c.distortion_model = "plumb_bob";
  c.D = {0, 0, 0, 0, 0};
  c.K = {f, 0, width / 2.0, 0, f, height / 2.0, 0, 0, 1};
  return c;
}
}  // namespace

TEST(CameraModel, RealCamerasPass) {
  EXPECT_EQ(referenceCalibration().validationError(), "");
  EXPECT_EQ(pinhole(1920, 1080, 1800).validationError(), "");
  EXPECT_EQ(pinhole(640, 512, 800).validationError(), "");
  EXPECT_EQ(pinhole(640, 512, 300).validationError(), "");  // a wide lens
  EXPECT_EQ(pinhole(8000, 8000, 9000).validationError(), "");  // 64 Mpx exactly
}

TEST(CameraModel, RefusesImplausibleFocalLengths) {
  CameraCalibration identity = referenceCalibration();
  identity.K = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  const std::string why = identity.validationError();
  EXPECT_NE(why.find("focal length fx = 1, fy = 1 px is implausible for a 1280 px wide image (expected 128 to 25600"),
            std::string::npos)
      << why;
  EXPECT_NE(why.find("not identity"), std::string::npos) << why;
  CameraCalibration huge = pinhole(1280, 1024, 1e6);
  EXPECT_NE(huge.validationError().find("implausible"), std::string::npos) << huge.validationError();
  CameraCalibration huge_fy = referenceCalibration();
  huge_fy.K[4] = 1e6;
  EXPECT_NE(huge_fy.validationError(), "");
  EXPECT_NE(pinhole(640, 512, 60).validationError().find("implausible"), std::string::npos);
  EXPECT_EQ(pinhole(640, 512, 64).validationError(), "");     // 0.1 x the width
  EXPECT_EQ(pinhole(640, 512, 12800).validationError(), "");  // 20 x
  EXPECT_NE(pinhole(640, 512, 12801).validationError(), "");
}

TEST(CameraModel, RefusesImplausibleImageSizesAndDistortion) {
  const std::string big = pinhole(20000, 20000, 20000).validationError();
  EXPECT_NE(big.find("exceeds the limit of 16384 px a side and 64 Mpx"), std::string::npos) << big;
  EXPECT_NE(pinhole(16384, 8192, 16384).validationError().find("exceeds"), std::string::npos);  // 134 Mpx
  EXPECT_NE(pinhole(0, 1024, 2400).validationError().find("not positive"), std::string::npos);
  CameraCalibration wild = referenceCalibration();
  wild.D[0] = 1e6;
  EXPECT_NE(wild.validationError().find("distortion coefficient 1e+06 is implausible"), std::string::npos)
      << wild.validationError();
  CameraCalibration nan = referenceCalibration();
  nan.D[4] = NAN;
  EXPECT_NE(nan.validationError().find("non-finite"), std::string::npos);
  CameraCalibration outside = referenceCalibration();
  outside.K[5] = -3;
  EXPECT_NE(outside.validationError().find("principal point"), std::string::npos);
}

// The YAML loader refuses numbers that do not fit, odd shapes and oversized lists without throwing
// anything but std::runtime_error.
TEST(CameraModel, CameraYamlRefusesOddInput) {
  const std::string good = cameraCalibrationToYaml(referenceCalibration());
  EXPECT_EQ(parseCameraCalibrationYaml(good, "good.yaml").width, 1280);
  const auto refused = [](const std::string& text, const std::string& part) {
    try {
      parseCameraCalibrationYaml(text, "odd.yaml");
      ADD_FAILURE() << "accepted: " << text;
    } catch (const std::runtime_error& e) {
      EXPECT_NE(std::string(e.what()).find(part), std::string::npos) << e.what();
      EXPECT_EQ(std::string(e.what()).rfind("odd.yaml: ", 0), 0u) << e.what();
    }
  };
  std::string wide = good;
  wide.replace(wide.find("image_width: 1280"), 17, "image_width: 4294968576");  // 2^32 + 1280
  refused(wide, "image_width 4294968576 is out of range");
  std::string text_width = good;
  text_width.replace(text_width.find("image_width: 1280"), 17, "image_width: wide");
  refused(text_width, "image_width must be an integer, not 'wide'");
  std::string huge = good;
  huge.replace(huge.find("image_width: 1280"), 17, "image_width: 100000");
  refused(huge, "exceeds the limit");
  std::string scalar = good;
  scalar.replace(scalar.find("camera_matrix:"), 14, "camera_matrix: 5\nold_camera_matrix:");
  refused(scalar, "camera_matrix.data must hold 9 numbers");
  std::string many = good;
  const std::size_t d = many.find("distortion_coefficients:");
  std::string zeros = "0";
  for (int i = 0; i < 10000; ++i) zeros += ", 0";
  many.insert(d, "distortion_coefficients: {data: [" + zeros + "]}\nold_");
  refused(many, "distortion_coefficients.data must hold 5 (plumb_bob) or 8");
  refused("[1, 2]", "not a camera calibration YAML");
  refused("image_width: [", "odd.yaml");
}

// fuzz_camera_yaml's round-trip check: a camera name that needs quoting was written bare and the
// file did not load again.
TEST(CameraModel, CameraYamlWritesNamesThatLoadAgain) {
  for (const char* name : {"x: y #z", "#1", "[a", "plain_name", "'quoted'"}) {
    CameraCalibration c = referenceCalibration();
    c.camera_name = name;
    const CameraCalibration again = parseCameraCalibrationYaml(cameraCalibrationToYaml(c), "again.yaml");
    EXPECT_EQ(again.camera_name, name);
  }
}
