#include "ground_node_localization/camera_model.h"

#include <cmath>
#include <fstream>
#include <iomanip>
#include <sstream>
#include <stdexcept>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <yaml-cpp/yaml.h>

namespace ground_node_localization {

namespace {

bool allFinite(const double* values, std::size_t n) {
  for (std::size_t i = 0; i < n; ++i)
    if (!std::isfinite(values[i])) return false;
  return true;
}

template <std::size_t N>
void readMatrix(const YAML::Node& root, const char* key, std::array<double, N>* out, bool required,
                const std::string& path) {
  const YAML::Node node = root[key];
  if (!node) {
    if (required) throw std::runtime_error(path + ": missing " + key);
    return;
  }
  const YAML::Node data = node["data"];
  if (!data || !data.IsSequence() || data.size() != N)
    throw std::runtime_error(path + ": " + key + ".data must hold " + std::to_string(N) + " numbers");
  for (std::size_t i = 0; i < N; ++i) (*out)[i] = data[i].as<double>();
}

}  // namespace

std::string CameraCalibration::validationError() const {
  std::ostringstream why;
  const double fx = K[0], fy = K[4], cx = K[2], cy = K[5];
  if (width <= 0 || height <= 0) {
    why << "image size " << width << " x " << height << " is not positive";
  } else if (!allFinite(K.data(), 9) || !allFinite(R.data(), 9) || !allFinite(P.data(), 12) ||
             !allFinite(D.data(), D.size())) {
    why << "non-finite value in K, D, R or P";
  } else if (!(fx > 0) || !(fy > 0)) {
    why << "focal length fx = " << fx << ", fy = " << fy << " must be > 0 (zero calibration?)";
  } else if (K[1] != 0 || K[3] != 0 || K[6] != 0 || K[7] != 0 || K[8] != 1) {
    why << "K is not an intrinsic matrix [fx 0 cx; 0 fy cy; 0 0 1] (skew is not supported)";
  } else if (cx < 0 || cx > width || cy < 0 || cy > height) {
    why << "principal point (" << cx << ", " << cy << ") lies outside the " << width << " x " << height << " image";
  } else if (fx / fy > 1.5 || fy / fx > 1.5) {
    why << "fx / fy = " << fx / fy << " is implausible";
  } else if (distortion_model != "plumb_bob" && distortion_model != "rational_polynomial") {
    why << "distortion_model '" << distortion_model << "' is not plumb_bob or rational_polynomial";
  } else if (distortion_model == "plumb_bob" && D.size() != 5) {
    why << "plumb_bob needs 5 distortion coefficients, not " << D.size();
  } else if (distortion_model == "rational_polynomial" && D.size() != 8) {
    why << "rational_polynomial needs 8 distortion coefficients, not " << D.size();
  } else {
    const cv::Matx33d r(R.data());
    const cv::Matx33d err = r * r.t() - cv::Matx33d::eye();
    if (cv::norm(err) > 1e-3 || std::abs(cv::determinant(r) - 1.0) > 1e-3) why << "R is not a rotation matrix";
  }
  return why.str();
}

CameraCalibration loadCameraCalibrationYaml(const std::string& path) {
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::BadFile&) {
    throw std::runtime_error(path + ": cannot read the file");
  } catch (const YAML::Exception& e) {
    throw std::runtime_error(path + ": " + e.what());
  }
  CameraCalibration calibration;
  try {
    if (!root.IsMap()) throw std::runtime_error(path + ": not a camera calibration YAML");
    if (!root["image_width"] || !root["image_height"]) throw std::runtime_error(path + ": missing image_width/height");
    calibration.width = root["image_width"].as<int>();
    calibration.height = root["image_height"].as<int>();
    if (root["camera_name"]) calibration.camera_name = root["camera_name"].as<std::string>();
    calibration.distortion_model = root["distortion_model"] ? root["distortion_model"].as<std::string>() : "plumb_bob";
    readMatrix(root, "camera_matrix", &calibration.K, true, path);
    readMatrix(root, "rectification_matrix", &calibration.R, false, path);
    readMatrix(root, "projection_matrix", &calibration.P, false, path);
    const YAML::Node d = root["distortion_coefficients"];
    if (!d) throw std::runtime_error(path + ": missing distortion_coefficients");
    for (const auto& value : d["data"]) calibration.D.push_back(value.as<double>());
  } catch (const YAML::Exception& e) {
    throw std::runtime_error(path + ": " + e.what());
  }
  const std::string error = calibration.validationError();
  if (!error.empty()) throw std::runtime_error(path + ": " + error);
  return calibration;
}

std::string cameraCalibrationToYaml(const CameraCalibration& c) {
  std::ostringstream out;
  out << std::setprecision(12);
  auto matrix = [&out](const char* key, int rows, int cols, const double* data) {
    out << key << ":\n  rows: " << rows << "\n  cols: " << cols << "\n  data: [";
    for (int i = 0; i < rows * cols; ++i) out << (i ? ", " : "") << data[i];
    out << "]\n";
  };
  out << "image_width: " << c.width << "\nimage_height: " << c.height << "\ncamera_name: "
      << (c.camera_name.empty() ? "camera" : c.camera_name) << "\n";
  matrix("camera_matrix", 3, 3, c.K.data());
  out << "distortion_model: " << c.distortion_model << "\n";
  matrix("distortion_coefficients", 1, static_cast<int>(c.D.size()), c.D.data());
  matrix("rectification_matrix", 3, 3, c.R.data());
  matrix("projection_matrix", 3, 4, c.P.data());
  return out.str();
}

CameraModel::CameraModel(const CameraCalibration& calibration) {
  std::string error;
  if (!create(calibration, this, &error)) throw std::invalid_argument("camera calibration: " + error);
}

bool CameraModel::create(const CameraCalibration& calibration, CameraModel* model, std::string* error) {
  const std::string why = calibration.validationError();
  if (!why.empty()) {
    if (error) *error = why;
    return false;
  }
  CameraModel m;
  m.calibration_ = calibration;
  m.width_ = calibration.width;
  m.height_ = calibration.height;
  m.camera_matrix_ = cv::Matx33d(calibration.K.data());
  m.distortion_ = cv::Mat(1, static_cast<int>(calibration.D.size()), CV_64F);
  m.has_distortion_ = false;
  for (std::size_t i = 0; i < calibration.D.size(); ++i) {
    m.distortion_.at<double>(0, static_cast<int>(i)) = calibration.D[i];
    if (calibration.D[i] != 0.0) m.has_distortion_ = true;
  }
  *model = m;
  return true;
}

std::vector<cv::Point2d> CameraModel::undistortToNormalized(const std::vector<cv::Point2d>& raw_px) const {
  std::vector<cv::Point2d> out;
  if (raw_px.empty()) return out;
  // Iterative inversion with more iterations than cv's default (5): at the image corners of a
  // long lens it converges in a few, but a strong wide-angle needs more.
  cv::undistortPoints(raw_px, out, camera_matrix_, distortion_, cv::noArray(), cv::noArray(),
                      cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 30, 1e-10));
  return out;
}

std::vector<cv::Point2d> CameraModel::undistortToIdeal(const std::vector<cv::Point2d>& raw_px) const {
  std::vector<cv::Point2d> out = undistortToNormalized(raw_px);
  for (auto& p : out) p = {fx() * p.x + camera_matrix_(0, 2), fy() * p.y + camera_matrix_(1, 2)};
  return out;
}

std::vector<cv::Point2d> CameraModel::distortNormalized(const std::vector<cv::Point2d>& normalized) const {
  std::vector<cv::Point3d> rays;
  rays.reserve(normalized.size());
  for (const auto& p : normalized) rays.emplace_back(p.x, p.y, 1.0);
  std::vector<cv::Point2d> out;
  if (rays.empty()) return out;
  cv::projectPoints(rays, cv::Vec3d(0, 0, 0), cv::Vec3d(0, 0, 0), camera_matrix_, distortion_, out);
  return out;
}

std::vector<cv::Point2d> CameraModel::project(const std::vector<cv::Point3d>& object_points,
                                              const Pose& object_in_camera) const {
  std::vector<cv::Point2d> out;
  if (object_points.empty()) return out;
  cv::Vec3d rvec;
  cv::Rodrigues(object_in_camera.rotation, rvec);
  cv::projectPoints(object_points, rvec, object_in_camera.translation, camera_matrix_, distortion_, out);
  return out;
}

cv::Vec3d CameraModel::ray(const cv::Point2d& raw_px) const {
  const cv::Point2d n = undistortToNormalized({raw_px})[0];
  return cv::normalize(cv::Vec3d(n.x, n.y, 1.0));
}

void CameraModel::undistortImage(const cv::Mat& raw, cv::Mat* undistorted) const {
  if (map_x_.empty()) {
    cv::initUndistortRectifyMap(camera_matrix_, distortion_, cv::noArray(), camera_matrix_, imageSize(), CV_16SC2,
                                map_x_, map_y_);
  }
  cv::remap(raw, *undistorted, map_x_, map_y_, cv::INTER_LINEAR);
}

CameraModel CameraModel::undistortedModel() const {
  CameraCalibration pinhole = calibration_;
  std::fill(pinhole.D.begin(), pinhole.D.end(), 0.0);
  return CameraModel(pinhole);
}

}  // namespace ground_node_localization
