// fuzz_camera_yaml: the ROS camera calibration YAML loader the tools use (detect_image:
// loadCameraCalibrationYaml -> parseCameraCalibrationYaml) on arbitrary text. It may refuse with
// std::runtime_error (never a yaml-cpp exception, which the tools would not expect); what it
// accepts must build a CameraModel whose point functions run.
#include <cmath>
#include <typeinfo>

#include <yaml-cpp/yaml.h>

#include "fuzz_support.h"
#include "ground_node_localization/camera_model.h"

namespace gnl_fuzz {

using namespace ground_node_localization;

int fuzzCameraYaml(const uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  CameraCalibration calibration;
  try {
    calibration = parseCameraCalibrationYaml(text, "camera.yaml");
  } catch (const std::runtime_error& e) {
    // YAML::Exception derives from std::runtime_error: it must have been translated.
    GNL_FUZZ_CHECK(dynamic_cast<const YAML::Exception*>(&e) == nullptr, std::string("yaml-cpp leaked: ") + e.what());
    GNL_FUZZ_CHECK(std::string(e.what()).rfind("camera.yaml: ", 0) == 0, e.what());
    return 0;
  }
  GNL_FUZZ_CHECK(calibration.validationError().empty(), calibration.validationError());
  CameraModel model;
  std::string error;
  GNL_FUZZ_CHECK(CameraModel::create(calibration, &model, &error), error);
  GNL_FUZZ_CHECK(model.valid(), "");
  const double w = calibration.width, h = calibration.height;
  const std::vector<cv::Point2d> corners = {{0, 0}, {w - 1, 0}, {w / 2, h / 2}, {0, h - 1}, {w - 1, h - 1}};
  const std::vector<cv::Point2d> normalized = model.undistortToNormalized(corners);
  GNL_FUZZ_CHECK(normalized.size() == corners.size(), "");
  model.distortNormalized(normalized);
  model.undistortToIdeal(corners);
  model.ray(corners[2]);
  Pose pose;
  pose.translation = {0.0, 0.0, 1.0};
  model.project({cv::Point3d(0, 0, 0), cv::Point3d(0.05, 0.05, 0)}, pose);
  model.undistortedModel();
  // Round trip through the writer the tests and tools use.
  const std::string yaml = cameraCalibrationToYaml(calibration);
  try {
    parseCameraCalibrationYaml(yaml, "camera.yaml");
  } catch (const std::runtime_error& e) {
    // Only a value on a bound can flip when written with 12 digits; anything else is a bug.
    const std::string why = e.what();
    GNL_FUZZ_CHECK(why.find("implausible") != std::string::npos || why.find("principal point") != std::string::npos ||
                       why.find("rotation") != std::string::npos,
                   "written calibration does not reload: " + why);
  }
  return 0;
}

}  // namespace gnl_fuzz

GNL_FUZZ_ENTRY(fuzzCameraYaml)
