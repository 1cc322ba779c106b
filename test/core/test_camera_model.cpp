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
