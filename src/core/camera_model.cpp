#include "ground_node_localization/camera_model.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <iomanip>
#include <limits>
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
  const YAML::Node data = node.IsMap() ? node["data"] : YAML::Node();
  if (!data || !data.IsSequence() || data.size() != N)
    throw std::runtime_error(path + ": " + key + ".data must hold " + std::to_string(N) + " numbers");
  for (std::size_t i = 0; i < N; ++i) (*out)[i] = data[i].as<double>();
}

// Plausibility bounds of a calibration. Image side and area: far beyond any camera this package
// is for (1280 x 1024), small enough that every per-frame buffer stays bounded.
constexpr int kMaxImageSidePx = 16384;
constexpr double kMaxImagePixels = 64e6;
// Focal length relative to the image width: 0.1 x is a ~160 degree fisheye, 20 x a ~3 degree
// telephoto; the reference camera has 2400 / 1280 = 1.9. An identity K (fx = 1) or a focal
// length in the wrong unit (1e6) falls outside.
constexpr double kMinFocalPerWidth = 0.1;
constexpr double kMaxFocalPerWidth = 20.0;
// Distortion coefficients: real lenses stay within a few tens (rational_polynomial's k4..k6 on
// wide lenses); a larger value is a corrupt calibration, and undistortion would not converge.
constexpr double kMaxDistortionCoefficient = 1000.0;

// Reads image_width / image_height: checked on the wide value before narrowing to int (no
// wrap-around of 4294967296 + 1280); the plausible range itself is validationError's.
int imageSide(const YAML::Node& node, const char* key, const std::string& path) {
  long long value = 0;
  try {
    value = node.as<long long>();
  } catch (const YAML::Exception&) {
    throw std::runtime_error(path + ": " + key + " must be an integer, not '" +
                             (node.IsScalar() ? node.Scalar() : std::string("a list or mapping")) + "'");
  }
  if (value < 0 || value > std::numeric_limits<int>::max())
    throw std::runtime_error(path + ": " + key + " " + std::to_string(value) + " is out of range (at most " +
                             std::to_string(kMaxImageSidePx) + " px)");
  return static_cast<int>(value);
}

}  // namespace

std::string CameraCalibration::validationError() const {
  std::ostringstream why;
  const double fx = K[0], fy = K[4], cx = K[2], cy = K[5];
  double max_abs_d = 0.0;
  for (double d : D) max_abs_d = std::max(max_abs_d, std::abs(d));
  if (width <= 0 || height <= 0) {
    why << "image size " << width << " x " << height << " is not positive";
  } else if (width > kMaxImageSidePx || height > kMaxImageSidePx ||
             static_cast<double>(width) * height > kMaxImagePixels) {
    why << "image size " << width << " x " << height << " exceeds the limit of " << kMaxImageSidePx
        << " px a side and " << kMaxImagePixels / 1e6 << " Mpx: check image_width / image_height";
  } else if (!allFinite(K.data(), 9) || !allFinite(R.data(), 9) || !allFinite(P.data(), 12) ||
             !allFinite(D.data(), D.size())) {
    why << "non-finite value in K, D, R or P";
  } else if (!(fx > 0) || !(fy > 0)) {
    why << "focal length fx = " << fx << ", fy = " << fy << " must be > 0 (zero calibration?)";
  } else if (fx < kMinFocalPerWidth * width || fx > kMaxFocalPerWidth * width || fy < kMinFocalPerWidth * width ||
             fy > kMaxFocalPerWidth * width) {
    why << "focal length fx = " << fx << ", fy = " << fy << " px is implausible for a " << width
        << " px wide image (expected " << kMinFocalPerWidth * width << " to " << kMaxFocalPerWidth * width
        << " px): K must be the calibrated camera matrix in pixels of this image size, not identity or scaled";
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
  } else if (max_abs_d > kMaxDistortionCoefficient) {
    why << "distortion coefficient " << max_abs_d << " is implausible (|D| must be <= " << kMaxDistortionCoefficient
        << "): recalibrate the camera";
  } else {
    const cv::Matx33d r(R.data());
    const cv::Matx33d err = r * r.t() - cv::Matx33d::eye();
    if (cv::norm(err) > 1e-3 || std::abs(cv::determinant(r) - 1.0) > 1e-3) why << "R is not a rotation matrix";
  }
  return why.str();
}

CameraCalibration loadCameraCalibrationYaml(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error(path + ": cannot read the file");
  std::stringstream text;
  text << in.rdbuf();
  if (in.bad()) throw std::runtime_error(path + ": cannot read the file");
  return parseCameraCalibrationYaml(text.str(), path);
}

CameraCalibration parseCameraCalibrationYaml(const std::string& text, const std::string& path) {
  YAML::Node root;
  try {
    root = YAML::Load(text);
  } catch (const YAML::Exception& e) {
    throw std::runtime_error(path + ": " + e.what());
  }
  CameraCalibration calibration;
  try {
    if (!root.IsMap()) throw std::runtime_error(path + ": not a camera calibration YAML");
    if (!root["image_width"] || !root["image_height"]) throw std::runtime_error(path + ": missing image_width/height");
    calibration.width = imageSide(root["image_width"], "image_width", path);
    calibration.height = imageSide(root["image_height"], "image_height", path);
    if (root["camera_name"]) calibration.camera_name = root["camera_name"].as<std::string>();
    calibration.distortion_model = root["distortion_model"] ? root["distortion_model"].as<std::string>() : "plumb_bob";
    readMatrix(root, "camera_matrix", &calibration.K, true, path);
    readMatrix(root, "rectification_matrix", &calibration.R, false, path);
    readMatrix(root, "projection_matrix", &calibration.P, false, path);
    const YAML::Node d = root["distortion_coefficients"];
    if (!d) throw std::runtime_error(path + ": missing distortion_coefficients");
    const YAML::Node d_data = d.IsMap() ? d["data"] : YAML::Node();
    // At most 8 (rational_polynomial); more is refused before anything is stored.
    if (!d_data || !d_data.IsSequence() || d_data.size() > 8)
      throw std::runtime_error(path + ": distortion_coefficients.data must hold 5 (plumb_bob) or 8 "
                                      "(rational_polynomial) numbers");
    for (const auto& value : d_data) calibration.D.push_back(value.as<double>());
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
  // The name as a YAML scalar, quoted when it needs it ("x: y"), so that the file loads again.
  YAML::Emitter name;
  name << (c.camera_name.empty() ? std::string("camera") : c.camera_name);
  out << "image_width: " << c.width << "\nimage_height: " << c.height << "\ncamera_name: "
      << (name.good() ? std::string(name.c_str(), name.size()) : c.camera_name) << "\n";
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
