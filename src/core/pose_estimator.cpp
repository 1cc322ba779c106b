#include "ground_node_localization/pose_estimator.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <sstream>
#include <stdexcept>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

#include "ground_node_localization/wearer_pose.h"
#include "grid_geometry.h"

namespace ground_node_localization {

using namespace grid_geometry;

namespace {

constexpr double kPi = 3.14159265358979323846;
// A fix from several nodes: a node whose residuals need a survey error of more than this many sigmas
// (a grid verified a pitch off, a moved sticker) is left out of it.
constexpr double kMaxSurveyShiftSigmas = 5.0;

// The stated uncertainty of fx, fy, cx, cy (projectPoints' calibration columns 6 - 9), 4 x 4.
cv::Mat calibrationCovariance(const CameraModel& camera, const PoseEstimatorParams& params) {
  cv::Mat cal_cov = cv::Mat::zeros(4, 4, CV_64F);
  cal_cov.at<double>(0, 0) = std::pow(params.focal_length_sigma * camera.fx(), 2);
  cal_cov.at<double>(1, 1) = std::pow(params.focal_length_sigma * camera.fy(), 2);
  cal_cov.at<double>(2, 2) = cal_cov.at<double>(3, 3) = std::pow(params.principal_point_sigma_px, 2);
  return cal_cov;
}

// The PnP's covariance in (rvec, tvec): Gauss-Newton (J^T J)^-1 sigma^2 from the residuals, plus the
// propagated calibration uncertainty (cal_params, a summand of cov_params).
struct PnpCovariance {
  cv::Mat cov_params, cal_params;
  cv::Mat jtj_inv, j_pose;  // 6 x 6; 2n x 6 (rows u, v per point)
};

PnpCovariance pnpCovariance(const std::vector<cv::Point3d>& object_points, const cv::Vec3d& rvec, const cv::Vec3d& tvec,
                            double rms, const CameraModel& camera, const PoseEstimatorParams& params,
                            double min_sigma_px) {
  PnpCovariance out;
  const int n_points = static_cast<int>(object_points.size());
  cv::Mat jacobian;
  std::vector<cv::Point2d> projected;
  cv::projectPoints(object_points, rvec, tvec, camera.cameraMatrix(), camera.distortion(), projected, jacobian);
  // Columns: rvec(3), tvec(3), f(2), c(2), distortion.
  out.j_pose = jacobian.colRange(0, 6).clone();
  const cv::Mat j_cal = jacobian.colRange(6, 10).clone();
  const double dof = std::max(1.0, 2.0 * n_points - 6);
  const double floor_px = std::max(params.min_pixel_sigma_px, min_sigma_px);
  const double sigma2 = std::max(floor_px * floor_px, rms * rms * n_points / dof);
  out.jtj_inv = (out.j_pose.t() * out.j_pose).inv(cv::DECOMP_SVD);
  out.cov_params = sigma2 * out.jtj_inv;
  const cv::Mat sensitivity = out.jtj_inv * out.j_pose.t() * j_cal;  // d(params) / d(calibration)
  out.cal_params = sensitivity * calibrationCovariance(camera, params) * sensitivity.t();
  out.cov_params += out.cal_params;
  return out;
}

// Numerical Jacobian of the camera's pose in the object frame (position, small rotation in that
// frame: PoseResult::covariance's order) w.r.t. (rvec, tvec) of the object in the camera.
cv::Mat cameraPoseJacobian(const cv::Vec3d& rvec, const cv::Vec3d& tvec) {
  const Pose camera_in_object = Pose::fromRvecTvec(rvec, tvec).inverse();
  cv::Mat j_out(6, 6, CV_64F);
  for (int p = 0; p < 6; ++p) {
    const double eps = 1e-6;
    cv::Vec3d rv = rvec, tv = tvec;
    if (p < 3) rv[p] += eps;
    else tv[p - 3] += eps;
    const Pose perturbed = Pose::fromRvecTvec(rv, tv).inverse();
    const cv::Vec3d dp = (perturbed.translation - camera_in_object.translation) / eps;
    // Small rotation from the skew-symmetric part (cv::Rodrigues returns 0 below 1e-5 rad).
    const cv::Matx33d delta = perturbed.rotation * camera_in_object.rotation.t();
    cv::Vec3d dr(0.5 * (delta(2, 1) - delta(1, 2)), 0.5 * (delta(0, 2) - delta(2, 0)), 0.5 * (delta(1, 0) - delta(0, 1)));
    dr /= eps;
    for (int q = 0; q < 3; ++q) {
      j_out.at<double>(q, p) = dp[q];
      j_out.at<double>(q + 3, p) = dr[q];
    }
  }
  return j_out;
}

// A fix whose tilt against the floor is the prediction's (a smeared sticker placed by a similarity:
// its picture is too soft to measure a tilt, and a free PnP turns pixel errors into centimetres of
// position through it). Solves the camera's position and heading in the node frame from the cells,
// the tilt held; the covariance has the pixels' share and the tilt's (its sigma, refitted), and the
// calibration's share separately (fx, fy, cx, cy through the same solve).
struct TiltHeldFit {
  bool ok = false;
  Pose camera_in_node;
  double rms = 0.0;
  cv::Matx66d covariance = cv::Matx66d::zeros(), calibration = cv::Matx66d::zeros();
};

TiltHeldFit fitWithTiltHeld(const std::vector<cv::Point3d>& object_points, const std::vector<cv::Point2d>& image_points,
                            const Pose& prior_camera_in_node, double tilt_sigma_rad, double pixel_sigma_px,
                            const CameraModel& camera, const PoseEstimatorParams& params) {
  TiltHeldFit out;
  const int n = static_cast<int>(object_points.size());
  // Parameters: camera position offset (3, node frame) and a turn about the node's +z, applied to `base`.
  auto apply = [](const Pose& base, const cv::Vec4d& q) {
    Pose p = Pose::rotationZ(q[3]) * Pose{base.rotation, cv::Vec3d(0, 0, 0)};
    p.translation = base.translation + cv::Vec3d(q[0], q[1], q[2]);
    return p;
  };
  auto residuals = [&](const Pose& camera_in_node, cv::Mat* r) {
    const Pose node_in_camera = camera_in_node.inverse();
    cv::Vec3d rvec;
    cv::Rodrigues(node_in_camera.rotation, rvec);
    std::vector<cv::Point2d> projected;
    cv::projectPoints(object_points, rvec, node_in_camera.translation, camera.cameraMatrix(), camera.distortion(),
                      projected);
    r->create(2 * n, 1, CV_64F);
    for (int i = 0; i < n; ++i) {
      r->at<double>(2 * i) = image_points[i].x - projected[i].x;
      r->at<double>(2 * i + 1) = image_points[i].y - projected[i].y;
    }
  };
  auto jacobian = [&](const Pose& base, cv::Mat* j) {
    cv::Mat r0, r1;
    residuals(base, &r0);
    j->create(2 * n, 4, CV_64F);
    for (int k = 0; k < 4; ++k) {
      cv::Vec4d dq(0, 0, 0, 0);
      dq[k] = 1e-6;
      residuals(apply(base, dq), &r1);
      j->col(k) = -(r1 - r0) / 1e-6;  // d(projection) / d(parameter)
    }
  };
  auto solve = [&](const Pose& start, Pose* solved) {
    Pose p = start;
    for (int iteration = 0; iteration < 20; ++iteration) {
      cv::Mat r, j;
      residuals(p, &r);
      jacobian(p, &j);
      cv::Mat step;
      if (!cv::solve(j.t() * j, j.t() * r, step, cv::DECOMP_SVD)) return false;
      const cv::Vec4d dq(step.at<double>(0), step.at<double>(1), step.at<double>(2), step.at<double>(3));
      if (!std::isfinite(dq[0] + dq[1] + dq[2] + dq[3])) return false;
      p = apply(p, dq);
      if (cv::norm(cv::Vec3d(dq[0], dq[1], dq[2])) < 1e-7 && std::abs(dq[3]) < 1e-8) break;
    }
    *solved = p;
    return true;
  };
  if (n < 3 || !solve(prior_camera_in_node, &out.camera_in_node)) return out;
  cv::Mat r, j;
  residuals(out.camera_in_node, &r);
  out.rms = std::sqrt(r.dot(r) / n);
  jacobian(out.camera_in_node, &j);
  const cv::Mat jtj_inv = (j.t() * j).inv(cv::DECOMP_SVD);
  const double dof = std::max(1.0, 2.0 * n - 4);
  const double floor_px = std::max(params.min_pixel_sigma_px, pixel_sigma_px);
  const double sigma2 = std::max(floor_px * floor_px, out.rms * out.rms * n / dof);
  // Into PoseResult::covariance's order (position, small rotations about the node's axes): the
  // parameters fill position and the z rotation.
  cv::Mat to_state = cv::Mat::zeros(6, 4, CV_64F);
  for (int k = 0; k < 3; ++k) to_state.at<double>(k, k) = 1.0;
  to_state.at<double>(5, 3) = 1.0;
  cv::Mat cov = to_state * (sigma2 * jtj_inv) * to_state.t();
  // The tilt's share: the fit redone with the tilt turned by one sigma about the node's x and y.
  for (int axis = 0; axis < 2 && tilt_sigma_rad > 0; ++axis) {
    cv::Vec3d w(0, 0, 0);
    w[axis] = tilt_sigma_rad;
    cv::Matx33d turn;
    cv::Rodrigues(w, turn);
    Pose tilted = out.camera_in_node;
    tilted.rotation = turn * tilted.rotation;
    Pose refit;
    if (!solve(tilted, &refit)) return out;
    cv::Mat column = cv::Mat::zeros(6, 1, CV_64F);
    for (int k = 0; k < 3; ++k) column.at<double>(k) = refit.translation[k] - out.camera_in_node.translation[k];
    column.at<double>(3 + axis) = tilt_sigma_rad;
    const cv::Matx33d d = refit.rotation * tilted.rotation.t();
    column.at<double>(5) = 0.5 * (d(1, 0) - d(0, 1));
    cov += column * column.t();
  }
  // The calibration's share through the same solve.
  {
    const Pose node_in_camera = out.camera_in_node.inverse();
    cv::Vec3d rvec;
    cv::Rodrigues(node_in_camera.rotation, rvec);
    std::vector<cv::Point2d> projected;
    cv::Mat full;
    cv::projectPoints(object_points, rvec, node_in_camera.translation, camera.cameraMatrix(), camera.distortion(),
                      projected, full);
    const cv::Mat sensitivity = jtj_inv * j.t() * full.colRange(6, 10);
    const cv::Mat cal = to_state * sensitivity * calibrationCovariance(camera, params) * sensitivity.t() * to_state.t();
    cov += cal;
    for (int a = 0; a < 6; ++a)
      for (int b = 0; b < 6; ++b) out.calibration(a, b) = 0.5 * (cal.at<double>(a, b) + cal.at<double>(b, a));
  }
  for (int a = 0; a < 6; ++a)
    for (int b = 0; b < 6; ++b) out.covariance(a, b) = 0.5 * (cov.at<double>(a, b) + cov.at<double>(b, a));
  out.ok = std::isfinite(out.rms) && out.camera_in_node.translation[2] > 0;
  return out;
}

// The measured cell of a labelled lattice that is clearly the darkest, when it is not cell 0 (the solid
// orientation square), else -1. Darkness is the paper's grey (the median of the midpoints between
// measured neighbours) minus the cell's mean grey over kSolidCellWindow of the code: a code is about half
// dark, blurred or not. "Clearly": the next darkest measured cell has less than `ratio` of its darkness
// (0: never). Measured on the 60 s walks and the test bags (3305 tracked fixes with the solid cell
// measured): the darkest code has 0.63 of the solid's darkness (median; 0.71 at the 99th percentile); of
// two codes the lighter has at least 0.79 of the darker's wherever cell 0 was not measured; the lattices
// a pitch off in fusion_bag_partial gave 0.57 - 0.59. `skip_spilling`: see below.
constexpr double kSolidCellWindow = 0.9;
// The paper midway between a cell and its lattice neighbours, sampled over a box of +-kSolidGapWindow
// pitches (the gap is half a pitch wide); a cell whose darkness reaches more than kSolidGapShare of its
// own there is not a clean square.
constexpr double kSolidGapWindow = 0.1;
constexpr double kSolidGapShare = 0.5;
int misplacedSolidCell(const cv::Mat& image, const Lattice& lattice, const std::array<bool, 9>& found,
                       const cv::Point2d& x_axis, const cv::Point2d& y_axis, const NodeModel& model, double ratio,
                       bool skip_spilling) {
  if (!(ratio > 0)) return -1;
  std::vector<double> gaps;
  auto greyAt = [&](const cv::Point2d& p) {
    const int x = static_cast<int>(std::lround(p.x)), y = static_cast<int>(std::lround(p.y));
    if (x >= 0 && y >= 0 && x < image.cols && y < image.rows) gaps.push_back(image.at<unsigned char>(y, x));
  };
  for (int cell = 0; cell < 9; ++cell) {
    if (!found[cell]) continue;
    if (cell % 3 < 2 && found[cell + 1]) greyAt(0.5 * (lattice[cell] + lattice[cell + 1]));
    if (cell / 3 < 2 && found[cell + 3]) greyAt(0.5 * (lattice[cell] + lattice[cell + 3]));
  }
  if (gaps.empty()) return -1;
  std::nth_element(gaps.begin(), gaps.begin() + gaps.size() / 2, gaps.end());
  const double paper = gaps[gaps.size() / 2];
  const double half = 0.5 * kSolidCellWindow * model.cell_size / model.cell_pitch;
  auto darknessAt = [&](const cv::Point2d& centre, double half_pitches) {  // NaN outside the image
    double sum = 0;
    int n = 0;
    visitCell(image, centre, x_axis, y_axis, half_pitches, [&](int, int, unsigned char v) { sum += v, ++n; });
    return n == 0 ? std::numeric_limits<double>::quiet_NaN() : paper - sum / n;
  };
  int darkest = -1;
  double most = -1e9, next = -1e9;
  for (int cell = 0; cell < 9; ++cell) {
    if (!found[cell]) continue;
    const double darkness = darknessAt(lattice[cell], half);
    if (!std::isfinite(darkness)) continue;
    // A solid square is dark within its cell only: the paper between it and each lattice neighbour stays
    // light (a smear of up to two codes darkens that midpoint by at most a quarter). Darkness that runs on
    // into a gap is an occluder's (a pallet board's dark gap over half a code), so with `skip_spilling`
    // that cell does not compete. Only then: without a prediction that rules a pitch off out, an occluder
    // beside a true solid square (a board over the next row) would hide the only evidence against a
    // lattice a pitch off (measured: fixes 2.6 - 3.1 cm off on the occluded fast walk at 15.7 s).
    bool spills = false;
    for (const int neighbour : {cell % 3 > 0 ? cell - 1 : -1, cell % 3 < 2 ? cell + 1 : -1, cell - 3, cell + 3}) {
      if (!skip_spilling || neighbour < 0 || neighbour > 8) continue;
      const double gap = darknessAt(0.5 * (lattice[cell] + lattice[neighbour]), kSolidGapWindow);
      spills = spills || (std::isfinite(gap) && gap > kSolidGapShare * darkness);
    }
    if (spills) continue;
    if (darkness > most) next = most, most = darkness, darkest = cell;
    else if (darkness > next) next = darkness;
  }
  if (darkest <= 0 || !(most > 0) || next >= ratio * most) return -1;
  return darkest;
}

}  // namespace

const char* orientationName(OrientationSource source) {
  switch (source) {
    case OrientationSource::kCode: return "code";
    case OrientationSource::kCorner: return "corner";
    case OrientationSource::kPrediction: return "prediction";
    default: return "ambiguous";
  }
}

const char* identificationName(IdentificationSource source) {
  return source == IdentificationSource::kDecoded ? "decoded" : "none";
}

std::string PoseEstimatorParams::validate() const {
  std::ostringstream why;
  auto check = [&why](bool ok, const char* name, double value, const char* range) {
    if (!ok && why.tellp() == 0) why << name << " = " << value << ": must be " << range;
  };
  check(min_codes_to_identify >= 1 && min_codes_to_identify <= 8, "min_codes_to_identify", min_codes_to_identify,
        "in [1, 8]");
  check(corner_std_ratio >= 0 && corner_std_ratio <= 1, "corner_std_ratio", corner_std_ratio, "in [0, 1]");
  check(corner_window >= 0.2 && corner_window <= 1, "corner_window", corner_window, "in [0.2, 1]");
  check(solid_cell_ratio >= 0 && solid_cell_ratio <= 1, "solid_cell_ratio", solid_cell_ratio, "in [0, 1]");
  check(flip_error_ratio >= 1 && flip_error_ratio <= 100, "flip_error_ratio", flip_error_ratio, "in [1, 100]");
  check(cv::norm(floor_normal_in_camera) > 1e-6, "floor_normal_in_camera", cv::norm(floor_normal_in_camera),
        "a non-zero vector");
  check(normal_prior_min_difference_rad >= 0 && normal_prior_min_difference_rad <= 1.5,
        "normal_prior_min_difference_rad", normal_prior_min_difference_rad, "in [0, 1.5]");
  check(max_rms_px >= 0.1 && max_rms_px <= 20, "max_rms_px", max_rms_px, "in [0.1, 20]");
  check(cell_outlier_ratio == 0 || (cell_outlier_ratio >= 1.5 && cell_outlier_ratio <= 100), "cell_outlier_ratio",
        cell_outlier_ratio, "0 (off) or in [1.5, 100]");
  check(min_outlier_residual_px >= 0 && min_outlier_residual_px <= 20, "min_outlier_residual_px",
        min_outlier_residual_px, "in [0, 20]");
  check(min_depth_m >= 0 && min_depth_m <= 10, "min_depth_m", min_depth_m, "in [0, 10]");
  check(max_depth_m >= min_depth_m && max_depth_m <= 100, "max_depth_m", max_depth_m, "in [min_depth_m, 100]");
  check(min_pixel_sigma_px >= 0 && min_pixel_sigma_px <= 5, "min_pixel_sigma_px", min_pixel_sigma_px, "in [0, 5]");
  check(focal_length_sigma >= 0 && focal_length_sigma <= 0.1, "focal_length_sigma", focal_length_sigma, "in [0, 0.1]");
  check(principal_point_sigma_px >= 0 && principal_point_sigma_px <= 20, "principal_point_sigma_px",
        principal_point_sigma_px, "in [0, 20]");
  return why.str();
}

PoseEstimator::PoseEstimator(const NodeModel& model, const NodeMap* node_map, const PoseEstimatorParams& params)
    : model_(model), node_map_(node_map), params_(params) {
  const std::string error = params.validate();
  if (!error.empty()) throw std::invalid_argument("PoseEstimator: " + error);
}
PoseResult PoseEstimator::estimate(const cv::Mat& image, const CameraModel& camera, const NodeGrid& grid,
                                   const CodeReadResult* codes) {
  PoseResult result;
  Stopwatch lap;
  auto fail = [&](FailureReason reason, const std::string& detail, const char* stage) {
    result.fix = false;
    result.reason = reason;
    result.detail = detail;
    result.times.push_back({stage, lap.lapMs()});
    if (codes && result.accepted_codes.empty() && result.refused_codes.empty()) {
      for (const auto& c : codes->codes) {
        if (c.accepted) result.accepted_codes.push_back(c);
        else result.refused_codes.push_back(c);
      }
    }
    return result;
  };
  result.grid.peaks_px = grid.peaks_px;
  result.grid.by_find_circles_grid = grid.by_find_circles_grid;
  result.grid.by_blur_model = grid.by_blur_model;
  result.grid.smear_factor = grid.smear_factor;
  result.grid.code_px = grid.code_px;
  if (!grid.found) {
    result.reason = grid.reason;
    result.detail = grid.detail;
    if (codes)
      for (const auto& c : codes->codes) {
        if (c.accepted) result.accepted_codes.push_back(c);
        else result.refused_codes.push_back(c);
      }
    return result;
  }
  if (!camera.valid()) return fail(FailureReason::kBadCalibration, "no valid camera model", "orientation");
  Lattice lattice;
  for (int cell = 0; cell < 9; ++cell) lattice[cell] = cv::Point2d(grid.lattice_px[cell]);
  const double pitch_per_code = model_.cell_pitch / model_.cell_size;
  (void)pitch_per_code;

  // ---------------------------------------------------------------- orientation
  cv::Point2d x_axis, y_axis;
  latticeAxes(lattice, &x_axis, &y_axis);
  const cv::Point2d lattice_x[4] = {x_axis, y_axis, -x_axis, -y_axis};  // node +x of labeling k
  std::vector<DecodedCode> code_list;
  if (codes) code_list = codes->codes;
  std::map<int, int> code_votes;  // labeling k -> codes supporting it
  const double pitch_px = 0.5 * (cv::norm(x_axis) + cv::norm(y_axis));
  for (auto& code : code_list) {
    if (!code.accepted) continue;
    // The cell the code sits in.
    int nearest = -1;
    double nearest_d = std::numeric_limits<double>::max();
    for (int cell = 0; cell < 9; ++cell) {
      const double d = cv::norm(cv::Point2d(code.centre) - lattice[cell]);
      if (d < nearest_d) {
        nearest_d = d;
        nearest = cell;
      }
    }
    if (nearest_d > 0.35 * pitch_px) {
      code.accepted = false;
      code.refusal = "geometry";
      continue;
    }
    // The labeling its finder L gives: its +x (corner 0 -> 1) and +y (corner 0 -> 3) directions.
    const cv::Point2d code_x = cv::Point2d(code.corners[1] - code.corners[0]);
    const cv::Point2d code_y = cv::Point2d(code.corners[3] - code.corners[0]);
    int best_k = 0;
    double best_score = -10;
    for (int kk = 0; kk < 4; ++kk) {
      const cv::Point2d lx = lattice_x[kk];
      const cv::Point2d ly = lattice_x[(kk + 1) % 4];
      const double score = lx.dot(code_x) / (cv::norm(lx) * cv::norm(code_x) + 1e-12) +
                           ly.dot(code_y) / (cv::norm(ly) * cv::norm(code_y) + 1e-12);
      if (score > best_score) {
        best_score = score;
        best_k = kk;
      }
    }
    // Its cell under that labeling must be the one its payload names.
    const int cell_in_label = offsetCell(latticeToLabel(cellOffset(nearest), best_k));
    if (best_score < 1.2 || cell_in_label != code.cell) {
      code.accepted = false;
      code.refusal = "geometry";
      continue;
    }
    ++code_votes[best_k];
  }
  // Codes disagreeing on the turn are all refused (two readings that do not fit together).
  if (code_votes.size() > 1) {
    for (auto& code : code_list)
      if (code.accepted) {
        code.accepted = false;
        code.refusal = "geometry";
      }
    code_votes.clear();
  }
  long long node_id = CodeReader::resolveAgreement(&code_list);
  for (const auto& code : code_list)
    if (code.accepted) result.accepted_codes.push_back(code);
    else result.refused_codes.push_back(code);
  // A payload is evidence, not proof: libdmtx misreads small symbols into other well-formed ids,
  // which a dense map mostly contains. The id needs min_codes_to_identify agreeing codes; fewer
  // still orient the grid (a misread does not turn the finder L), the id then stays unknown.
  if (node_id >= 0 && static_cast<int>(result.accepted_codes.size()) < params_.min_codes_to_identify) node_id = -1;

  // Standard deviations of the grey inside the cells (raw image, grid-aligned windows): the solid cell 0
  // is the one without texture.
  const double corner_half = 0.5 * params_.corner_window * model_.cell_size / model_.cell_pitch;
  auto cellStd = [&](int cell) {
    double s = 0, s2 = 0;
    int n = 0;
    visitCell(image, lattice[cell], x_axis, y_axis, corner_half, [&](int, int, unsigned char v) {
      s += v;
      s2 += static_cast<double>(v) * v;
      ++n;
    });
    return n > 1 ? std::sqrt(std::max(0.0, (s2 - s * s / n) / (n - 1))) : 0.0;
  };
  const int corner_cells[4] = {0, 2, 6, 8};  // lattice order
  std::array<double, 4> corner_std{};
  for (int i = 0; i < 4; ++i) corner_std[i] = cellStd(corner_cells[i]);
  // The labeling that puts lattice corner i into cell 0.
  auto labelForCorner = [&](int i) {
    for (int kk = 0; kk < 4; ++kk)
      if (offsetCell(latticeToLabel(cellOffset(corner_cells[i]), kk)) == 0) return kk;
    return 0;
  };
  int order[4] = {0, 1, 2, 3};
  std::sort(order, order + 4, [&](int a, int b) { return corner_std[a] < corner_std[b]; });
  const double corner_ratio = corner_std[order[1]] > 0 ? corner_std[order[0]] / corner_std[order[1]] : 1.0;
  int chosen_k;
  if (!code_votes.empty()) {
    chosen_k = code_votes.begin()->first;
    result.oriented_by = OrientationSource::kCode;
    result.candidate_margin = static_cast<float>(code_votes.begin()->second + 1);
  } else if (grid.labelled) {
    // Verified against a prediction: the lattice order is the node's own cell order. A lattice a pitch
    // off fits a node whose border row is cut or covered about as well (it takes the floor past the
    // sticker for a row of cells), and the prediction's window holds both. The solid cell 0 tells: the
    // darkest cell by its mean grey (a code is about half dark, in blur too), so when a measured cell
    // other than 0 is clearly the darkest, the lattice is off by that cell's offset.
    const int solid = misplacedSolidCell(image, lattice, grid.cell_found, x_axis, y_axis, model_,
                                         params_.solid_cell_ratio, grid.pitch_off_outside_search);
    if (solid > 0)
      return fail(FailureReason::kNoGrid,
                  "the verified lattice is a pitch off: its cell " + std::to_string(solid) +
                      ", not cell 0, is the solid orientation square (solid_cell_ratio)",
                  "orientation");
    chosen_k = 0;
    result.oriented_by = OrientationSource::kPrediction;
    result.candidate_margin = 1.0f;
  } else {
    chosen_k = labelForCorner(order[0]);
    result.oriented_by = corner_ratio < params_.corner_std_ratio ? OrientationSource::kCorner
                                                                 : OrientationSource::kAmbiguous;
    result.candidate_margin = static_cast<float>(corner_ratio > 0 ? 1.0 / corner_ratio : 1.0);
  }
  if (node_id >= 0) {
    result.node_id = node_id;
    result.identified_by = IdentificationSource::kDecoded;
  }
  // Corner std-devs in the chosen cell order 0, 2, 6, 8.
  for (int i = 0; i < 4; ++i) {
    const int lattice_cell = offsetCell(labelToLattice(cellOffset(corner_cells[i]), chosen_k));
    for (int j = 0; j < 4; ++j)
      if (corner_cells[j] == lattice_cell) result.grid.corner_std[i] = static_cast<float>(corner_std[j]);
  }
  result.times.push_back({"orientation", lap.lapMs()});

  // ---------------------------------------------------------------- pose
  // The cells measured (all nine, but for a partial node verified against a prediction).
  struct Solution {
    cv::Vec3d rvec, tvec;
    double rms;
    bool plausible;
    std::vector<double> residuals_px;  // per point, in the order of object_points
  };
  std::array<bool, 9> used = grid.cell_found;
  std::vector<cv::Point3d> object_points;
  std::vector<cv::Point2d> image_points;
  std::vector<int> point_cells;  // lattice cell of each point
  std::vector<Solution> solutions;
  const cv::Vec3d prior = cv::normalize(params_.floor_normal_in_camera);
  const int fewest_cells = std::max(4, std::min(9, grid.min_cells));
  for (;;) {
    object_points.clear(), image_points.clear(), point_cells.clear(), solutions.clear();
    for (int cell = 0; cell < 9; ++cell) {  // lattice labeling
      if (!used[cell]) continue;
      const auto xy = model_.cellCentre(cell);
      object_points.emplace_back(xy[0], xy[1], 0.0);
      image_points.push_back(lattice[cell]);
      point_cells.push_back(cell);
    }
    if (object_points.size() < 4) return fail(FailureReason::kBadGeometry, "fewer than 4 cells to solve the pose from", "pnp");
    const std::vector<cv::Point2d> normalized_points = camera.undistortToNormalized(image_points);
    std::vector<cv::Mat> rvecs, tvecs;
    try {
      cv::solvePnPGeneric(object_points, normalized_points, cv::Matx33d::eye(), cv::noArray(), rvecs, tvecs, false,
                          cv::SOLVEPNP_IPPE);
    } catch (const cv::Exception& e) {
      return fail(FailureReason::kBadGeometry, std::string("PnP failed: ") + e.what(), "pnp");
    }
    for (std::size_t i = 0; i < rvecs.size(); ++i) {
      Solution s;
      s.rvec = cv::Vec3d(rvecs[i]);
      s.tvec = cv::Vec3d(tvecs[i]);
      // Levenberg-Marquardt in raw pixels, through the distortion model.
      cv::solvePnPRefineLM(object_points, image_points, camera.cameraMatrix(), camera.distortion(), s.rvec, s.tvec);
      std::vector<cv::Point2d> projected;
      cv::projectPoints(object_points, s.rvec, s.tvec, camera.cameraMatrix(), camera.distortion(), projected);
      double sum = 0;
      for (std::size_t j = 0; j < object_points.size(); ++j) {
        s.residuals_px.push_back(cv::norm(projected[j] - image_points[j]));
        sum += s.residuals_px.back() * s.residuals_px.back();
      }
      s.rms = std::sqrt(sum / object_points.size());
      cv::Matx33d r;
      cv::Rodrigues(s.rvec, r);
      const cv::Vec3d normal(r(0, 2), r(1, 2), r(2, 2));
      // The node's face must look at the camera and lie in front of it.
      s.plausible = normal.dot(s.tvec) < 0 && s.tvec[2] > 0;
      solutions.push_back(s);
    }
    std::sort(solutions.begin(), solutions.end(), [](const Solution& a, const Solution& b) {
      if (a.plausible != b.plausible) return a.plausible;
      return a.rms < b.rms;
    });
    // A labelled grid's cells are named by the prediction, not by the lattice: one whose code an occluder
    // half covers is measured off. While the fit is bad, or (opt-in, cell_outlier_ratio) one cell's
    // residual stands out from the others' (a fit RMS under max_rms_px can hide one cell 5 px off among
    // eight good ones), and more than min_cells remain, drop the worst.
    if (!grid.labelled || solutions.empty() || static_cast<int>(object_points.size()) <= fewest_cells) break;
    const std::vector<double>& residuals = solutions[0].residuals_px;
    const auto worst = std::max_element(residuals.begin(), residuals.end());
    std::vector<double> sorted = residuals;
    std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
    const double median = sorted[sorted.size() / 2];
    const bool outlier = params_.cell_outlier_ratio > 0 && *worst > params_.min_outlier_residual_px &&
                         *worst > params_.cell_outlier_ratio * median;
    const bool bad_fit = !solutions[0].plausible || solutions[0].rms > params_.max_rms_px || outlier;
    if (!bad_fit) break;
    used[point_cells[worst - residuals.begin()]] = false;
  }
  result.cells_used = used;
  if (solutions.empty() || !solutions[0].plausible)
    return fail(FailureReason::kBadGeometry, "no PnP solution with the node in front of the camera", "pnp");
  std::size_t chosen = 0;
  if (solutions.size() > 1 && solutions[1].plausible) {
    const double ratio = solutions[1].rms / std::max(1e-9, solutions[0].rms);
    result.flip_error_ratio = static_cast<float>(ratio);
    if (ratio < params_.flip_error_ratio && params_.use_normal_prior) {
      auto prior_angle = [&](const Solution& s) {
        cv::Matx33d r;
        cv::Rodrigues(s.rvec, r);
        return std::acos(std::max(-1.0, std::min(1.0, cv::Vec3d(r(0, 2), r(1, 2), r(2, 2)).dot(prior))));
      };
      // The prior decides only when it tells the two apart (not, e.g., when the camera looks
      // straight down and both normals are equally far from it).
      const double a0 = prior_angle(solutions[0]), a1 = prior_angle(solutions[1]);
      if (a1 + params_.normal_prior_min_difference_rad < a0) chosen = 1;
    }
    if (chosen == 1) result.flip_error_ratio = static_cast<float>(1.0 / ratio);
  }
  const Solution& best = solutions[chosen];
  result.reprojection_error_px = static_cast<float>(best.rms);
  if (best.rms > params_.max_rms_px) {
    std::ostringstream why;
    why << "reprojection RMS " << best.rms << " px > max_rms_px " << params_.max_rms_px;
    return fail(FailureReason::kBadGeometry, why.str(), "pnp");
  }
  if (best.tvec[2] < params_.min_depth_m || cv::norm(best.tvec) > params_.max_depth_m) {
    std::ostringstream why;
    why << "node at " << cv::norm(best.tvec) << " m, outside [" << params_.min_depth_m << ", " << params_.max_depth_m
        << "] m";
    return fail(FailureReason::kBadGeometry, why.str(), "pnp");
  }
  Pose camera_in_lattice = Pose::fromRvecTvec(best.rvec, best.tvec).inverse();
  if (grid.by_blur_model && grid.prior_tilt_sigma_rad > 0 && chosen_k == 0) {
    // The smeared sticker's cells: position and heading from them, the tilt the prediction's.
    const TiltHeldFit held = fitWithTiltHeld(object_points, image_points, grid.prior_node_in_camera.inverse(),
                                             grid.prior_tilt_sigma_rad, grid.pixel_sigma_px, camera, params_);
    if (!held.ok) return fail(FailureReason::kBadGeometry, "the smeared sticker's fit with the predicted tilt failed", "pnp");
    if (held.rms > params_.max_rms_px) {
      std::ostringstream why;
      why << "reprojection RMS " << held.rms << " px > max_rms_px " << params_.max_rms_px << " (predicted tilt held)";
      return fail(FailureReason::kBadGeometry, why.str(), "pnp");
    }
    camera_in_lattice = held.camera_in_node;
    result.tilt_held = true;
    result.reprojection_error_px = static_cast<float>(held.rms);
    result.covariance = held.covariance;
    result.calibration_covariance = held.calibration;
  } else {
    const PnpCovariance pnp =
        pnpCovariance(object_points, best.rvec, best.tvec, best.rms, camera, params_, grid.pixel_sigma_px);
    const cv::Mat& cov_params = pnp.cov_params;
    const cv::Mat& cal_params = pnp.cal_params;
    const cv::Mat j_out = cameraPoseJacobian(best.rvec, best.tvec);
    cv::Mat cov_lattice = j_out * cov_params * j_out.t();
    // Into the chosen labeling's node frame (turned about z): rotate both the position and the
    // rotation blocks.
    const Pose turn = Pose::rotationZ(-chosen_k * kPi / 2.0);  // lattice frame -> chosen node frame
    cv::Mat rot6 = cv::Mat::zeros(6, 6, CV_64F);
    for (int a = 0; a < 3; ++a)
      for (int b = 0; b < 3; ++b) rot6.at<double>(a, b) = rot6.at<double>(a + 3, b + 3) = turn.rotation(a, b);
    const cv::Mat cov_node = rot6 * cov_lattice * rot6.t();
    const cv::Mat cal_node = rot6 * j_out * cal_params * j_out.t() * rot6.t();
    for (int a = 0; a < 6; ++a)
      for (int b = 0; b < 6; ++b) {
        result.covariance(a, b) = 0.5 * (cov_node.at<double>(a, b) + cov_node.at<double>(b, a));
        result.calibration_covariance(a, b) = 0.5 * (cal_node.at<double>(a, b) + cal_node.at<double>(b, a));
      }
  }

  // The four candidates, chosen first: candidate i is labeling chosen_k + i.
  const GroundNode* node = node_id >= 0 && node_map_ ? node_map_->find(node_id) : nullptr;
  Pose map_from_node;
  if (node) {
    map_from_node = Pose::rotationZ(node->yaw);
    map_from_node.translation = cv::Vec3d(node->x, node->y, node_map_->floorHeight());
  }
  for (int i = 0; i < 4; ++i) {
    const int kk = (chosen_k + i) % 4;
    // Labeling kk's node frame has its +x along the lattice's rot^kk(+x): lattice = Rz(kk*90) * node.
    const Pose camera_in_node = Pose::rotationZ(-kk * kPi / 2.0) * camera_in_lattice;
    result.camera_in_node.push_back(camera_in_node);
    if (node) result.camera_in_map.push_back(map_from_node * camera_in_node);
  }
  for (int cell = 0; cell < 9; ++cell)
    result.image_points[cell] = cv::Point2f(lattice[offsetCell(labelToLattice(cellOffset(cell), chosen_k))]);
  result.fix = true;
  result.times.push_back({"pnp", lap.lapMs()});
  return result;
}

PoseResult PoseEstimator::estimateJoint(const cv::Mat& image, const CameraModel& camera, const NodeGrid& grid,
                                        long long target_id, const std::vector<OtherNodeGrid>& others,
                                        const SurveyUncertainty& survey, const CodeReadResult* codes) {
  PoseResult single = estimate(image, camera, grid, codes);
  Stopwatch lap;
  const GroundNode* target = node_map_ ? node_map_->find(target_id) : nullptr;
  // Only a fix in the target's own cell order (labelled, not turned by a code) whose codes, if any
  // named a node, named the target: the other nodes' points are placed by the target's survey.
  bool in_node_order = single.fix && grid.labelled && target;
  for (int cell = 0; cell < 9 && in_node_order; ++cell)
    in_node_order = single.image_points[cell] == grid.lattice_px[cell];
  if (!in_node_order || others.empty() || (single.node_id >= 0 && single.node_id != target_id)) return single;

  // Every measured point in the target node's frame (the others through the surveyed map), with the
  // node it belongs to: 0 the target, i + 1 others[i].
  struct NodePoints {
    long long node_id;
    Pose node_in_target;
    std::vector<int> cells;  // node cell of each point
    std::vector<cv::Point2d> pixels;  // its measured centre, raw pixels
  };
  std::vector<NodePoints> nodes;
  nodes.push_back({target_id, Pose(), {}, {}});
  for (int cell = 0; cell < 9; ++cell)
    if (single.cells_used[cell]) {
      nodes[0].cells.push_back(cell);
      nodes[0].pixels.emplace_back(grid.lattice_px[cell]);
    }
  const Pose target_in_map = nodeInMap(*target, node_map_->floorHeight());
  for (const OtherNodeGrid& other : others) {
    const GroundNode* node = node_map_->find(other.node_id);
    if (!node || other.node_id == target_id || !other.grid.found || !other.grid.labelled ||
        other.grid.cellsFound() < std::max(4, other.grid.min_cells))
      continue;
    NodePoints np{other.node_id, target_in_map.inverse() * nodeInMap(*node, node_map_->floorHeight()), {}, {}};
    for (int cell = 0; cell < 9; ++cell)
      if (other.grid.cell_found[cell]) {
        np.cells.push_back(cell);
        np.pixels.emplace_back(other.grid.lattice_px[cell]);
      }
    nodes.push_back(np);
  }
  const Pose target_in_camera_single = single.camera_in_node[0].inverse();

  // Generalised least squares: each node's points move together with its survey error, so their
  // image errors are correlated within a node: covariance sigma_px^2 I + sum_n J_n D J_n^T (J_n: the
  // projections' derivative in node n's survey error x, y, yaw; D: the survey's variances). Unweighted,
  // a 2 mm survey error between two nodes would tilt the fit by far more than the pixels do. A node whose
  // residuals its own survey error does not explain (a grid a pitch off, a code under a shoe) leaves; the
  // target stays. The pixel noise is the target's own fit's (its residuals, floored at min_pixel_sigma_px).
  const double pixel_floor_px = std::max(params_.min_pixel_sigma_px, grid.pixel_sigma_px);
  const double pixel_var = std::max(pixel_floor_px * pixel_floor_px,
                                    single.reprojection_error_px * single.reprojection_error_px * single.cellsUsed() /
                                        std::max(1.0, 2.0 * single.cellsUsed() - 6.0));
  const cv::Matx33d survey_var = cv::Matx33d::diag({survey.position_sigma_m * survey.position_sigma_m,
                                                    survey.position_sigma_m * survey.position_sigma_m,
                                                    survey.yaw_sigma_rad * survey.yaw_sigma_rad});
  std::vector<cv::Point3d> object_points;
  std::vector<cv::Point2d> image_points;
  std::vector<std::size_t> point_node;
  cv::Vec3d rvec, tvec;
  cv::Mat jacobian, j_pose, j_cal, weight, normal_inv;  // at the solution
  std::vector<cv::Point2d> projected;                   // at the solution
  double rms = 0.0;
  // d(projections) / d(survey error of node n: x, y, yaw about its origin), 2N x 3, at (rvec, tvec): a
  // point moved by dP moves in the camera by R dP, which the projection sees as a translation (the
  // tvec columns of projectPoints' Jacobian, `j_at`).
  auto surveyJacobian = [&](std::size_t n, const cv::Mat& j_at) {
    cv::Matx33d r;
    cv::Rodrigues(rvec, r);
    cv::Mat jn = cv::Mat::zeros(static_cast<int>(2 * object_points.size()), 3, CV_64F);
    const cv::Vec3d origin = nodes[n].node_in_target.translation;
    for (std::size_t j = 0; j < object_points.size(); ++j) {
      if (point_node[j] != n) continue;
      const double rx = object_points[j].x - origin[0], ry = object_points[j].y - origin[1];
      const cv::Matx33d moves(1, 0, -ry, 0, 1, rx, 0, 0, 0);  // columns: dP per unit dx, dy, dyaw
      const int row = static_cast<int>(2 * j);
      const cv::Matx23d j_t(j_at.at<double>(row, 3), j_at.at<double>(row, 4), j_at.at<double>(row, 5),
                            j_at.at<double>(row + 1, 3), j_at.at<double>(row + 1, 4), j_at.at<double>(row + 1, 5));
      const cv::Matx23d d = j_t * r * moves;
      for (int c = 0; c < 3; ++c) jn.at<double>(row, c) = d(0, c), jn.at<double>(row + 1, c) = d(1, c);
    }
    return jn;
  };
  auto residualOf = [&](const std::vector<cv::Point2d>& at) {  // measured minus projected, 2N x 1
    cv::Mat residual(static_cast<int>(2 * at.size()), 1, CV_64F);
    for (std::size_t j = 0; j < at.size(); ++j) {
      residual.at<double>(static_cast<int>(2 * j)) = image_points[j].x - at[j].x;
      residual.at<double>(static_cast<int>(2 * j + 1)) = image_points[j].y - at[j].y;
    }
    return residual;
  };
  // First, each other node against the target's own fix: where that fix and the survey put its cells,
  // within their uncertainty (a grid verified a pitch off is a pitch away; the joint fit alone could
  // partly bend to it).
  {
    std::vector<cv::Point3d> target_points;
    for (int cell : nodes[0].cells) {
      const auto xy = model_.cellCentre(cell);
      target_points.emplace_back(xy[0], xy[1], 0.0);
    }
    cv::Vec3d rvec_single;
    cv::Rodrigues(target_in_camera_single.rotation, rvec_single);
    const cv::Vec3d tvec_single = target_in_camera_single.translation;
    const PnpCovariance own = pnpCovariance(target_points, rvec_single, tvec_single, single.reprojection_error_px,
                                            camera, params_, grid.pixel_sigma_px);
    for (std::size_t n = 1; n < nodes.size();) {
      rvec = rvec_single, tvec = tvec_single;
      object_points.clear(), point_node.clear();
      for (int cell : nodes[n].cells) {
        const auto xy = model_.cellCentre(cell);
        object_points.push_back(cv::Point3d(nodes[n].node_in_target.apply({xy[0], xy[1], 0.0})));
        point_node.push_back(n);
      }
      std::vector<cv::Point2d> own_projected;
      cv::Mat own_jacobian;
      cv::projectPoints(object_points, rvec, tvec, camera.cameraMatrix(), camera.distortion(), own_projected,
                        own_jacobian);
      const cv::Mat jn = surveyJacobian(n, own_jacobian);
      // The mean of its cells: measured, predicted, and the prediction's covariance.
      const double k = static_cast<double>(own_projected.size());
      cv::Mat j_mean = cv::Mat::zeros(2, 6, CV_64F), jn_mean = cv::Mat::zeros(2, 3, CV_64F);
      cv::Point2d measured(0, 0), predicted(0, 0);
      for (std::size_t j = 0; j < own_projected.size(); ++j) {
        measured += nodes[n].pixels[j] / k;
        predicted += own_projected[j] / k;
        j_mean += own_jacobian(cv::Range(static_cast<int>(2 * j), static_cast<int>(2 * j + 2)), cv::Range(0, 6)) / k;
        jn_mean += jn.rowRange(static_cast<int>(2 * j), static_cast<int>(2 * j + 2)) / k;
      }
      const cv::Mat c = j_mean * own.cov_params * j_mean.t() + jn_mean * cv::Mat(survey_var) * jn_mean.t() +
                        (pixel_var / k) * cv::Mat::eye(2, 2, CV_64F);
      const cv::Mat d = (cv::Mat_<double>(2, 1) << measured.x - predicted.x, measured.y - predicted.y);
      const double sigmas = std::sqrt(std::max(0.0, cv::Mat(d.t() * c.inv(cv::DECOMP_SVD) * d).at<double>(0)));
      if (!(sigmas <= kMaxSurveyShiftSigmas)) nodes.erase(nodes.begin() + static_cast<std::ptrdiff_t>(n));
      else ++n;
    }
  }
  for (;;) {
    if (nodes.size() < 2) return single;
    object_points.clear(), image_points.clear(), point_node.clear();
    bool converged = false;
    for (std::size_t n = 0; n < nodes.size(); ++n)
      for (std::size_t i = 0; i < nodes[n].cells.size(); ++i) {
        const auto xy = model_.cellCentre(nodes[n].cells[i]);
        object_points.push_back(cv::Point3d(nodes[n].node_in_target.apply({xy[0], xy[1], 0.0})));
        image_points.push_back(nodes[n].pixels[i]);
        point_node.push_back(n);
      }
    const int rows = static_cast<int>(2 * object_points.size());
    cv::Rodrigues(target_in_camera_single.rotation, rvec);
    tvec = target_in_camera_single.translation;
    // Gauss-Newton; the last pass only evaluates at the solution (projections, Jacobians, weight).
    for (int iteration = 0; iteration < 7; ++iteration) {
      cv::projectPoints(object_points, rvec, tvec, camera.cameraMatrix(), camera.distortion(), projected, jacobian);
      j_pose = jacobian.colRange(0, 6);
      j_cal = jacobian.colRange(6, 10);
      // The measurement covariance is block-diagonal, a block per node (its points are contiguous).
      weight = cv::Mat::zeros(rows, rows, CV_64F);
      for (std::size_t n = 0, first = 0; n < nodes.size(); first += 2 * nodes[n].cells.size(), ++n) {
        const cv::Range block(static_cast<int>(first), static_cast<int>(first + 2 * nodes[n].cells.size()));
        const cv::Mat jn = surveyJacobian(n, jacobian).rowRange(block);
        const cv::Mat measurement = pixel_var * cv::Mat::eye(block.size(), block.size(), CV_64F) +
                                    jn * cv::Mat(survey_var) * jn.t();
        cv::Mat(measurement.inv(cv::DECOMP_CHOLESKY)).copyTo(weight(block, block));
      }
      normal_inv = (j_pose.t() * weight * j_pose).inv(cv::DECOMP_SVD);
      if (converged || iteration == 6) break;
      const cv::Mat step = normal_inv * j_pose.t() * weight * residualOf(projected);
      for (int k = 0; k < 3; ++k) rvec[k] += step.at<double>(k), tvec[k] += step.at<double>(k + 3);
      converged = cv::norm(step) < 1e-8;  // radians and metres: far below the covariance
    }
    // Per node: the part of its residuals that its own survey error does not explain (the best shift
    // of that node, least squares, taken out), and how many sigmas of the survey that shift is.
    double unexplained = 0.0;
    std::size_t worst = 0;
    double worst_badness = -1.0;
    bool target_bad = false;
    const cv::Mat residual_all = residualOf(projected);
    for (std::size_t n = 0; n < nodes.size(); ++n) {
      std::vector<int> rows_n;
      for (std::size_t j = 0; j < point_node.size(); ++j)
        if (point_node[j] == n) rows_n.push_back(static_cast<int>(2 * j)), rows_n.push_back(static_cast<int>(2 * j + 1));
      const cv::Mat jn_all = surveyJacobian(n, jacobian);
      cv::Mat jn(static_cast<int>(rows_n.size()), 3, CV_64F), rn(static_cast<int>(rows_n.size()), 1, CV_64F);
      for (std::size_t k = 0; k < rows_n.size(); ++k) {
        jn_all.row(rows_n[k]).copyTo(jn.row(static_cast<int>(k)));
        rn.at<double>(static_cast<int>(k)) = residual_all.at<double>(rows_n[k]);
      }
      const cv::Mat shift = (jn.t() * jn).inv(cv::DECOMP_SVD) * jn.t() * rn;
      const cv::Mat rest = rn - jn * shift;
      const double rest_sum = rest.dot(rest);
      unexplained += rest_sum;
      const double node_rms = std::sqrt(rest_sum / (0.5 * rows_n.size()));
      const double shift_sigmas = std::sqrt(std::max(0.0, cv::Mat(shift.t() * cv::Mat(survey_var.inv()) * shift).at<double>(0)));
      const double badness = std::max(node_rms / params_.max_rms_px, shift_sigmas / kMaxSurveyShiftSigmas);
      if (n == 0) target_bad = badness > 1.0;
      else if (badness > worst_badness) worst_badness = badness, worst = n;
    }
    rms = std::sqrt(unexplained / object_points.size());
    // A bad target: the other nodes disagree with it (its own fit was good); the worst leaves.
    if (worst > 0 && (worst_badness > 1.0 || target_bad)) {
      nodes.erase(nodes.begin() + static_cast<std::ptrdiff_t>(worst));
      continue;
    }
    break;
  }
  const Pose node_in_camera = Pose::fromRvecTvec(rvec, tvec);
  if (!std::isfinite(rms) || node_in_camera.translation[2] < params_.min_depth_m ||
      cv::norm(node_in_camera.translation) > params_.max_depth_m)
    return single;

  // Covariance: (J^T W J)^-1 holds the pixels' and the surveys' shares; the calibration's follows
  // through the same fit. The surveys and the calibration recur from fix to fix.
  PoseResult result = single;
  const cv::Mat fit = normal_inv * j_pose.t() * weight;  // 6 x 2N: d(rvec, tvec) / d(projections)
  const cv::Mat cal_params = (fit * j_cal) * calibrationCovariance(camera, params_) * (fit * j_cal).t();
  cv::Mat survey_params = cv::Mat::zeros(6, 6, CV_64F);
  for (std::size_t n = 0; n < nodes.size(); ++n) {
    const cv::Mat a = fit * surveyJacobian(n, jacobian);
    survey_params += a * cv::Mat(survey_var) * a.t();
  }
  // Residuals larger than the model allows (chi^2 per degree of freedom over 1) widen it, as the
  // one-node fit's residuals do.
  const cv::Mat residual = residualOf(projected);
  const double chi2 = cv::Mat(residual.t() * weight * residual).at<double>(0);
  const double scale = std::max(1.0, chi2 / std::max(1.0, residual.rows - 6.0));
  const cv::Mat j_out = cameraPoseJacobian(rvec, tvec);
  const cv::Mat cov = j_out * (scale * normal_inv + cal_params) * j_out.t();
  const cv::Mat recurring = j_out * (cal_params + survey_params) * j_out.t();
  for (int r = 0; r < 6; ++r)
    for (int c = 0; c < 6; ++c) {
      result.covariance(r, c) = 0.5 * (cov.at<double>(r, c) + cov.at<double>(c, r));
      result.calibration_covariance(r, c) = 0.5 * (recurring.at<double>(r, c) + recurring.at<double>(c, r));
    }
  for (std::size_t n = 1; n < nodes.size(); ++n) result.joint_node_ids.push_back(nodes[n].node_id);
  result.survey_in_covariance = true;
  result.joint_target_id = target_id;
  const Pose camera_in_target = node_in_camera.inverse();
  result.camera_in_node.clear();
  result.camera_in_map.clear();
  for (int i = 0; i < 4; ++i) {
    result.camera_in_node.push_back(Pose::rotationZ(-i * kPi / 2.0) * camera_in_target);
    if (result.node_id >= 0) result.camera_in_map.push_back(target_in_map * result.camera_in_node.back());
  }
  result.reprojection_error_px = static_cast<float>(rms);
  result.times.push_back({"pnp_joint", lap.lapMs()});
  return result;
}

}  // namespace ground_node_localization
