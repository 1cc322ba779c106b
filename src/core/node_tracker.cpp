#include "ground_node_localization/node_tracker.h"

#include <algorithm>
#include <cmath>
#include <sstream>

namespace ground_node_localization {

namespace {

// The base in the map for a planar pose, with the odometry's tilt and the given height.
Pose baseInMap(const Pose2D& planar, const cv::Matx33d& tilt, double z) {
  Pose base = Pose::rotationZ(planar.yaw);
  base.rotation = base.rotation * tilt;
  base.translation = {planar.x, planar.y, z};
  return base;
}

// A rotation about x (axis 0), y (axis 1) or z (axis 2).
cv::Matx33d smallRotation(int axis, double angle_rad) {
  const double c = std::cos(angle_rad), s = std::sin(angle_rad);
  if (axis == 2) return cv::Matx33d(c, -s, 0, s, c, 0, 0, 0, 1);
  return axis == 0 ? cv::Matx33d(1, 0, 0, 0, c, -s, 0, s, c) : cv::Matx33d(c, 0, s, 0, 1, 0, -s, 0, c);
}

bool finitePose(const Pose& p) {
  for (int i = 0; i < 9; ++i)
    if (!std::isfinite(p.rotation.val[i])) return false;
  return std::isfinite(p.translation[0]) && std::isfinite(p.translation[1]) && std::isfinite(p.translation[2]);
}

// The camera predicted from the last fix's (TrackState::camera_anchor): the fix's camera in the map, then
// the base's motion since in the odometry (the anchor base's frame) carried into the camera by the mount.
// Parameter d of the 12 (`step` along it; d < 0: none): 0-2 the fix camera's position (map), 3-5 its
// rotation (small angles about the map's axes), 6-8 the motion's translation (anchor base frame), 9-11 its
// rotation (about the anchor base's axes, applied at the end of the motion).
struct AnchoredCamera {
  Pose camera_in_map;
  Pose motion;  // base at the stamp in the base at the fix
  Pose camera_in_base;

  Pose at(int d, double step) const {
    Pose fix = camera_in_map, m = motion;
    if (d >= 0 && d < 3) fix.translation[d] += step;
    if (d >= 3 && d < 6) fix.rotation = smallRotation(d - 3, step) * fix.rotation;
    if (d >= 6 && d < 9) m.translation[d - 6] += step;
    if (d >= 9) m.rotation = m.rotation * smallRotation(d - 9, step);
    return fix * camera_in_base.inverse() * m * camera_in_base;
  }
};

struct Projection {
  bool in_front = false;
  std::array<cv::Point2d, 4> corners;  // the sticker's
  std::array<cv::Point2d, 4> grid;     // the grid's: the cells with half a cell around them
  std::array<cv::Point2d, 9> cells;
  cv::Point2d centre;
  double depth_m = 0.0;
};

// Corners, cell centres and centre of `node` in raw pixels, the camera at `camera_in_map`.
Projection projectNode(const GroundNode& node, double floor_height, const NodeModel& model, const Pose& camera_in_map,
                       const CameraModel& camera) {
  Projection out;
  Pose node_in_map = Pose::rotationZ(node.yaw);
  node_in_map.translation = {node.x, node.y, floor_height};
  const Pose node_in_camera = camera_in_map.inverse() * node_in_map;
  const double h = model.sticker_size / 2.0;
  std::vector<cv::Point3d> points = {{-h, -h, 0}, {h, -h, 0}, {h, h, 0}, {-h, h, 0}, {0, 0, 0}};
  for (int k = 0; k < 9; ++k) {
    const auto c = model.cellCentre(k);
    points.emplace_back(c[0], c[1], 0.0);
  }
  const double g = model.cell_pitch + 0.75 * model.cell_size;
  for (const cv::Point3d& q : std::vector<cv::Point3d>{{-g, -g, 0}, {g, -g, 0}, {g, g, 0}, {-g, g, 0}}) points.push_back(q);
  // Every corner well in front of the camera, or the projection is meaningless.
  for (int i = 0; i < 4; ++i)
    if (node_in_camera.apply(cv::Vec3d(points[i].x, points[i].y, 0.0))[2] < 0.05) return out;
  const std::vector<cv::Point2d> px = camera.project(points, node_in_camera);
  for (int i = 0; i < 4; ++i) out.corners[i] = px[i];
  out.centre = px[4];
  for (int k = 0; k < 9; ++k) out.cells[k] = px[5 + k];
  for (int i = 0; i < 4; ++i) out.grid[i] = px[14 + i];
  out.depth_m = cv::norm(node_in_camera.translation);
  out.in_front = true;
  for (const auto& p : px)
    if (!std::isfinite(p.x) || !std::isfinite(p.y)) out.in_front = false;
  return out;
}

double polygonSide(const std::array<cv::Point2d, 4>& corners) {
  double sum = 0.0;
  for (int i = 0; i < 4; ++i) sum += cv::norm(corners[i] - corners[(i + 1) % 4]);
  return sum / 4.0;
}

}  // namespace

std::string TrackerParams::validate() const {
  std::ostringstream why;
  auto range = [&](const char* name, double v, double lo, double hi) {
    if (!(v >= lo && v <= hi) && why.str().empty()) why << name << " = " << v << ": must be in [" << lo << ", " << hi << "]";
  };
  range("window_sigmas", window_sigmas, 1.0, 10.0);
  range("window_margin_px", window_margin_px, 0.0, 200.0);
  range("max_window_fraction", max_window_fraction, 0.001, 1.0);
  range("exposure_s", exposure_s, 0.0, 0.1);
  range("code_px_tolerance", code_px_tolerance, 0.05, 1.0);
  range("max_footprint_m", max_footprint_m, 0.5, 50.0);
  range("height_sigma_m", height_sigma_m, 0.0, 1.0);
  range("tilt_sigma_rad", tilt_sigma_rad, 0.0, 0.2);
  range("min_cells", min_cells, 4, 9);
  range("max_joint_nodes", max_joint_nodes, 1, 6);
  return why.str();
}

namespace {
// How far verification searches for a predicted node's grid: window_sigmas of its centre's largest
// sigma, plus window_margin_px (raw pixels).
double searchRadiusPx(const cv::Matx22d& centre_covariance, const TrackerParams& params) {
  const cv::Matx22d& c = centre_covariance;
  return params.window_sigmas * largestPositionSigma(c(0, 0), c(0, 1), c(1, 1)) + params.window_margin_px;
}
}  // namespace

TrackPrediction predictNodes(const TrackState& state, double stamp_s, const Pose& base_in_odom,
                             const Pose* base_in_odom_before, double before_dt_s, const Pose& camera_in_base,
                             const CameraModel& camera, const NodeMap& map, const TrackerParams& params) {
  TrackPrediction out;
  out.identity_unconfirmed = state.start_unconfirmed;
  if (!params.enabled) {
    out.reason = "disabled";
    return out;
  }
  if (!state.trusted) {
    out.reason = "untrusted: " + (state.reason.empty() ? std::string("no_absolute_pose") : state.reason);
    return out;
  }
  if (!camera.valid()) {
    out.reason = "bad_calibration";
    return out;
  }
  const Pose2D odom = Pose2D::fromPose(base_in_odom);
  if (!std::isfinite(odom.x) || !std::isfinite(odom.y) || !std::isfinite(odom.yaw) ||
      !std::isfinite(base_in_odom.translation[2])) {
    out.reason = "odometry_not_finite";
    return out;
  }
  // The anchor carried forward. The detector has no odometer: the path since the anchor is taken as the
  // straight displacement, which the window margin covers between fixes a fraction of a second apart.
  OdometryFusion fusion(state.fusion);
  fusion.setPose(state.anchor_stamp_s, state.anchor_base_in_map, state.anchor_covariance, state.anchor_base_in_odom);
  const Pose2D motion = state.anchor_base_in_odom.inverse().compose(odom);
  const double exposure_s = blurExposureS(state, params);
  out.exposure_s = exposure_s;
  out.wearer = fusion.predict(stamp_s, odom, std::hypot(motion.x, motion.y));
  if (!out.wearer.valid) {
    out.reason = "fix_too_old";
    return out;
  }
  if (3.0 * out.wearer.position_sigma_m() > state.fusion.projection_max_distance_m) {
    out.reason = "too_uncertain";
    return out;
  }
  const double z = base_in_odom.translation[2] + state.odom_origin_z_m;
  const cv::Matx33d tilt = base_in_odom.tilt();
  const Pose camera_in_map = baseInMap(out.wearer.base_in_map, tilt, z) * camera_in_base;

  // The camera's motion back to the earlier odometry reading, for the blur: applied to whichever camera
  // a node is predicted from (the planar pose's or the last fix's), so that the blur is the motion alone
  // and not the difference between the two predictions.
  bool have_before = base_in_odom_before != nullptr && before_dt_s > 0 && finitePose(base_in_odom) &&
                     finitePose(*base_in_odom_before);
  Pose camera_motion_back;
  if (have_before)
    camera_motion_back = camera_in_base.inverse() * base_in_odom.inverse() * *base_in_odom_before * camera_in_base;

  // The last fix's node, predicted from that fix's camera (TrackState::camera_anchor): only while the
  // fix is the fusion's anchor, so that both describe the same moment.
  const bool anchored = params.anchor_on_last_fix && state.camera_anchor && state.camera_anchor_node_id >= 0 &&
                        std::fabs(state.camera_anchor_stamp_s - state.anchor_stamp_s) < 1e-6 &&
                        finitePose(state.camera_anchor_in_map) && finitePose(state.camera_anchor_base_in_odom) &&
                        finitePose(base_in_odom);
  const AnchoredCamera anchor_camera{state.camera_anchor_in_map,
                                     state.camera_anchor_base_in_odom.inverse() * base_in_odom, camera_in_base};
  const Pose anchored_camera_in_map = anchor_camera.at(-1, 0.0);
  // Its uncertainty: the fix's own (independent) part, then the odometry's relative error over the motion:
  // the scale error on the displacement, the heading random walk on all three axes over the time since,
  // and the mount's error, which the motion carried through it brings back in (its rotation times the
  // displacement, its offset times the turn).
  cv::Matx<double, 12, 12> anchored_sigma = cv::Matx<double, 12, 12>::zeros();
  if (anchored) {
    for (int r = 0; r < 6; ++r)
      for (int c = 0; c < 6; ++c) anchored_sigma(r, c) = state.camera_anchor_covariance(r, c);
    const double moved_m = cv::norm(anchor_camera.motion.translation);
    const double turned_rad = Pose().angleTo(anchor_camera.motion);
    const double dt_s = std::max(0.0, stamp_s - state.camera_anchor_stamp_s);
    const double rw = state.fusion.vo_heading_rw_deg_per_sqrt_s * M_PI / 180.0;
    const double translation_var = std::pow(state.fusion.vo_scale_error * moved_m, 2) +
                                   std::pow(state.mount_rotation_sigma_rad * moved_m, 2) +
                                   std::pow(state.mount_position_sigma_m * turned_rad, 2);
    for (int k = 6; k < 9; ++k) anchored_sigma(k, k) = translation_var;
    for (int k = 9; k < 12; ++k) anchored_sigma(k, k) = rw * rw * dt_s;
  }

  // Candidates: the map's nodes within max_footprint_m of the camera's floor point below it.
  const cv::Vec3d eye = camera_in_map.translation;
  const NodeModel& model = map.model();
  const cv::Size size = camera.imageSize();
  const cv::Rect frame(0, 0, size.width, size.height);
  // The uncertainty the window spans: x, y, yaw from the prediction; the height (the fix's and the
  // odometry's scale error on the height change since the anchor) and the odometry's tilt.
  // (The first 6 of 12 parameters: the anchored camera's are 12, and both share the Jacobian's shape.)
  cv::Matx<double, 12, 12> planar_sigma = cv::Matx<double, 12, 12>::zeros();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) planar_sigma(r, c) = out.wearer.covariance(r, c);
  const double height_change = std::fabs(base_in_odom.translation[2] - state.anchor_odom_z_m);
  planar_sigma(3, 3) = params.height_sigma_m * params.height_sigma_m +
                       std::pow(state.fusion.vo_scale_error * height_change, 2);
  planar_sigma(4, 4) = planar_sigma(5, 5) = params.tilt_sigma_rad * params.tilt_sigma_rad;
  struct Raw {
    const GroundNode* node;
    Projection mean;
    bool from_last_fix;
  };
  std::vector<Raw> seen;
  for (const GroundNode* node : map.withinRadius(eye[0], eye[1], params.max_footprint_m)) {
    const bool from_fix = anchored && node->id == state.camera_anchor_node_id;
    Projection p = projectNode(*node, map.floorHeight(), model, from_fix ? anchored_camera_in_map : camera_in_map,
                               camera);
    if (!p.in_front) continue;
    // The sticker's bounding box must meet the image (cv::Rect's | ignores empty rectangles: by hand).
    double lo_x = 1e18, lo_y = 1e18, hi_x = -1e18, hi_y = -1e18;
    for (const auto& c : p.corners)
      lo_x = std::min(lo_x, c.x), lo_y = std::min(lo_y, c.y), hi_x = std::max(hi_x, c.x), hi_y = std::max(hi_y, c.y);
    if (lo_x > size.width || lo_y > size.height || hi_x < 0 || hi_y < 0) continue;
    seen.push_back({node, p, from_fix});
  }
  if (seen.empty()) {
    out.reason = "no_node_in_view";
    return out;
  }
  std::sort(seen.begin(), seen.end(), [](const Raw& a, const Raw& b) { return a.mean.depth_m < b.mean.depth_m; });

  for (const Raw& raw : seen) {
    PredictedNode pn;
    pn.node_id = raw.node->id;
    const Projection& p = raw.mean;
    for (int i = 0; i < 4; ++i) pn.corners_px[i] = cv::Point2f(p.corners[i]);
    for (int k = 0; k < 9; ++k) pn.cells_px[k] = cv::Point2f(p.cells[k]);
    pn.centre_px = cv::Point2f(p.centre);
    pn.distance_m = p.depth_m;
    pn.whole_in_view = true;
    for (const auto& c : p.corners)
      if (c.x < 0 || c.y < 0 || c.x > size.width - 1 || c.y > size.height - 1) pn.whole_in_view = false;
    pn.code_px = polygonSide(p.corners) * model.cell_size / model.sticker_size;
    // A fifth of a code looser than verification's own test: the prediction is a few pixels off at the border.
    const double cell_margin = (kCellInViewMarginCodes - 0.2) * pn.code_px;
    auto cellsInside = [&](double m) {  // cells at least m pixels inside the image
      return static_cast<int>(std::count_if(p.cells.begin(), p.cells.end(), [&](const cv::Point2d& c) {
        return c.x >= m && c.y >= m && c.x <= size.width - 1 - m && c.y <= size.height - 1 - m;
      }));
    };
    pn.cells_in_view = cellsInside(cell_margin);
    // Jacobians of the five points (corners, centre) in the prediction's parameters, finite differences:
    // the planar pose's 6 (x, y, yaw, height, tilt) or, for the last fix's node, the anchored camera's 12.
    pn.from_last_fix = raw.from_last_fix;
    const int n_params = raw.from_last_fix ? 12 : 6;
    const cv::Matx<double, 12, 12>& node_sigma = raw.from_last_fix ? anchored_sigma : planar_sigma;
    const Pose& node_camera = raw.from_last_fix ? anchored_camera_in_map : camera_in_map;
    std::array<cv::Matx<double, 2, 12>, 5> jac;
    for (auto& j : jac) j = cv::Matx<double, 2, 12>::zeros();
    bool jacobian_ok = true;
    for (int d = 0; d < n_params && jacobian_ok; ++d) {
      const double h = 1e-3;  // metres and radians
      Pose moved;
      if (raw.from_last_fix) {
        moved = anchor_camera.at(d, h);
      } else {
        Pose2D shifted = out.wearer.base_in_map;
        if (d < 3) (d == 0 ? shifted.x : d == 1 ? shifted.y : shifted.yaw) += h;
        Pose base = baseInMap(shifted, tilt, d == 3 ? z + h : z);
        if (d >= 4) base.rotation = base.rotation * smallRotation(d - 4, h);
        moved = base * camera_in_base;
      }
      const Projection q = projectNode(*raw.node, map.floorHeight(), model, moved, camera);
      if (!q.in_front) {
        jacobian_ok = false;
        break;
      }
      for (int i = 0; i < 5; ++i) {
        const cv::Point2d a = i < 4 ? p.grid[i] : p.centre, b = i < 4 ? q.grid[i] : q.centre;
        jac[i](0, d) = (b.x - a.x) / h;
        jac[i](1, d) = (b.y - a.y) / h;
      }
    }
    if (!jacobian_ok) continue;
    double lo_u = 1e18, lo_v = 1e18, hi_u = -1e18, hi_v = -1e18;
    for (int i = 0; i < 4; ++i) {
      const cv::Matx22d c = jac[i] * node_sigma * jac[i].t();
      const double du = params.window_sigmas * std::sqrt(std::max(0.0, c(0, 0))) + params.window_margin_px;
      const double dv = params.window_sigmas * std::sqrt(std::max(0.0, c(1, 1))) + params.window_margin_px;
      lo_u = std::min(lo_u, p.grid[i].x - du), hi_u = std::max(hi_u, p.grid[i].x + du);
      lo_v = std::min(lo_v, p.grid[i].y - dv), hi_v = std::max(hi_v, p.grid[i].y + dv);
    }
    pn.centre_covariance = jac[4] * node_sigma * jac[4].t();
    {  // as GridFinder::verify's search reaches: its radius, at most a pitch
      const double pitch = 0.5 * (cv::norm(p.cells[4] - p.cells[3]) + cv::norm(p.cells[4] - p.cells[1]));
      pn.cells_reachable = cellsInside(cell_margin - std::min(searchRadiusPx(pn.centre_covariance, params), pitch));
    }
    const double clamp = 4.0 * (size.width + size.height);  // keeps an absurd window representable
    lo_u = std::max(lo_u, -clamp), lo_v = std::max(lo_v, -clamp), hi_u = std::min(hi_u, clamp), hi_v = std::min(hi_v, clamp);
    pn.window = cv::Rect(static_cast<int>(std::floor(lo_u)), static_cast<int>(std::floor(lo_v)),
                         static_cast<int>(std::ceil(hi_u - lo_u)) + 1, static_cast<int>(std::ceil(hi_v - lo_v)) + 1);
    // The homography node plane -> ideal pixels: K [r1 r2 t].
    Pose node_in_map = Pose::rotationZ(raw.node->yaw);
    node_in_map.translation = {raw.node->x, raw.node->y, map.floorHeight()};
    const Pose node_in_camera = node_camera.inverse() * node_in_map;
    const cv::Matx33d& k = camera.cameraMatrix();
    const cv::Matx33d rt(node_in_camera.rotation(0, 0), node_in_camera.rotation(0, 1), node_in_camera.translation[0],
                         node_in_camera.rotation(1, 0), node_in_camera.rotation(1, 1), node_in_camera.translation[1],
                         node_in_camera.rotation(2, 0), node_in_camera.rotation(2, 1), node_in_camera.translation[2]);
    pn.homography = k * rt;
    // The pose a smeared sticker's fit keeps the tilt of: always the planar pose's camera, whose tilt is
    // the odometry's (gravity) through the mount, with that sigma. The last fix's camera carries its own
    // PnP's tilt, which a single node leaves uncertain by a degree or more.
    pn.node_in_camera = camera_in_map.inverse() * node_in_map;
    pn.tilt_sigma_rad = std::hypot(params.tilt_sigma_rad, state.mount_rotation_sigma_rad);
    if (have_before) {
      const Projection b = projectNode(*raw.node, map.floorHeight(), model, node_camera * camera_motion_back, camera);
      if (b.in_front) pn.blur_px = cv::Vec2d(p.centre.x - b.centre.x, p.centre.y - b.centre.y) * (exposure_s / before_dt_s);
    }
    out.nodes.push_back(pn);
  }
  if (out.nodes.empty()) {
    out.reason = "no_node_in_view";
    return out;
  }
  // Ambiguity: another node's centre (at the mean) inside a window.
  for (PredictedNode& a : out.nodes) {
    a.unambiguous = true;
    for (const PredictedNode& b : out.nodes)
      if (&a != &b && a.window.contains(cv::Point(cvRound(b.centre_px.x), cvRound(b.centre_px.y)))) a.unambiguous = false;
  }
  // The target: the nearest node wholly in view (its codes are the largest), else the nearest partial one.
  for (std::size_t i = 0; i < out.nodes.size() && out.target < 0; ++i)
    if (out.nodes[i].whole_in_view) out.target = static_cast<int>(i);
  for (std::size_t i = 0; i < out.nodes.size() && out.target < 0; ++i)
    if (out.nodes[i].cells_in_view >= params.min_cells) out.target = static_cast<int>(i);
  // Else a node the search may find enough cells of (verification takes the cells in view where the
  // lattice fits): the first frame of a node entering the view after a gap.
  for (std::size_t i = 0; i < out.nodes.size() && out.target < 0; ++i)
    if (out.nodes[i].cells_reachable >= params.min_cells) out.target = static_cast<int>(i);
  if (out.target < 0) {
    out.reason = "no_node_in_view";
    return out;
  }
  const PredictedNode& target = out.nodes[static_cast<std::size_t>(out.target)];
  const double clipped = static_cast<double>(clipToImage(target.window, size).area());
  out.window_fraction = clipped / (static_cast<double>(size.width) * size.height);
  if (!target.unambiguous) {
    out.reason = "ambiguous_window";
    out.target = -1;
    return out;
  }
  if (out.window_fraction > params.max_window_fraction) {
    out.reason = "window_too_large";
    out.target = -1;
    return out;
  }
  (void)frame;
  out.valid = true;
  return out;
}

std::vector<int> jointNodeIndices(const TrackPrediction& prediction, const cv::Size& image_size,
                                  const TrackerParams& params) {
  std::vector<int> out;
  if (!prediction.valid || prediction.target < 0) return out;
  const double frame_area = static_cast<double>(image_size.width) * image_size.height;
  for (std::size_t i = 0; i < prediction.nodes.size(); ++i) {
    if (static_cast<int>(out.size()) + 1 >= params.max_joint_nodes) break;
    const PredictedNode& node = prediction.nodes[i];
    if (static_cast<int>(i) == prediction.target || !node.unambiguous || node.cells_in_view < params.min_cells) continue;
    if (static_cast<double>(clipToImage(node.window, image_size).area()) > params.max_window_fraction * frame_area) continue;
    out.push_back(static_cast<int>(i));
  }
  return out;
}

NodeRoi roiFromPrediction(const cv::Mat& image, const PredictedNode& node, const NodeModel& model,
                          const NodeDetectorParams& detector, const TrackerParams& params) {
  NodeRoi roi;
  roi.rect = clipToImage(node.window, image.size());
  roi.at_border = roi.rect != node.window;
  roi.centre = node.centre_px;
  roi.sticker_px = static_cast<float>(node.code_px * model.sticker_size / model.cell_size);
  roi.min_code_px = static_cast<float>(node.code_px * (1.0 - params.code_px_tolerance));
  roi.max_code_px = static_cast<float>(node.code_px * (1.0 + params.code_px_tolerance));
  roi.feature_count = 0;
  // Focus on the sticker-sized centre, as the search detector measures it.
  const int side = std::max(4, static_cast<int>(std::lround(roi.sticker_px)));
  const cv::Rect focus_rect =
      clipToImage(cv::Rect(static_cast<int>(std::lround(node.centre_px.x - side / 2.0)),
                           static_cast<int>(std::lround(node.centre_px.y - side / 2.0)), side, side),
                  image.size()) &
      roi.rect;
  const cv::Rect measured = focus_rect.area() > 0 ? focus_rect : roi.rect;
  if (measured.area() > 0 && !image.empty()) {
    double mean = 0.0;
    const double focus = NodeDetector::focusMeasure(image(measured), detector.blur_gaussian_sigma_px, &mean);
    roi.focus_measure = static_cast<float>(focus);
    roi.mean_intensity = static_cast<float>(mean);
    roi.sharp = focus > detector.blur_alpha * mean;
  }
  return roi;
}

GridPrediction gridPredictionOf(const PredictedNode& node, const TrackerParams& params) {
  GridPrediction out;
  out.cells_px = node.cells_px;
  out.corners_px = node.corners_px;
  out.node_in_camera = node.node_in_camera;
  out.tilt_sigma_rad = node.tilt_sigma_rad;
  out.window = node.window;
  out.code_px = node.code_px;
  const cv::Matx22d& c = node.centre_covariance;
  out.centre_sigma_px = largestPositionSigma(c(0, 0), c(0, 1), c(1, 1));
  out.search_radius_px = searchRadiusPx(c, params);
  out.blur_px = node.blur_px;
  out.min_cells = params.min_cells;
  return out;
}

double blurExposureS(const TrackState& state, const TrackerParams& params) {
  const double measured = state.measured_exposure_s;
  return params.learn_exposure && std::isfinite(measured) && measured > 0 ? measured : params.exposure_s;
}

bool gridMatchesPrediction(const NodeGrid& grid, const PredictedNode& node, const TrackerParams& params,
                           double* distance_sigmas) {
  if (!grid.found) return false;
  const cv::Point2f d = grid.lattice_px[4] - node.centre_px;
  const double floor = params.window_margin_px * params.window_margin_px / (params.window_sigmas * params.window_sigmas);
  cv::Matx22d c = node.centre_covariance;
  c(0, 0) += floor, c(1, 1) += floor;
  const cv::Vec2d r(d.x, d.y);
  const double m2 = (r.t() * c.inv() * r)(0);
  const double m = std::sqrt(std::max(0.0, m2));
  if (distance_sigmas) *distance_sigmas = m;
  return std::isfinite(m) && m <= params.window_sigmas;
}

NodeGrid verifyPredictedNode(const GridFinder& finder, const cv::Mat& image, const GridPrediction& prediction,
                             const PredictedNode& gate, const TrackerParams& params, const CameraModel& camera) {
  double sigmas = 0.0;
  std::string notes;  // why the smeared-sticker fits failed
  StageTimes times;
  // One try: the grid when it is the predicted node; else false, with a note why for a fit (`what`).
  auto accepted = [&](NodeGrid* grid, const char* what) {
    times.insert(times.end(), grid->times.begin(), grid->times.end());
    if (grid->found && gridMatchesPrediction(*grid, gate, params, &sigmas)) return true;
    if (what)  // a fit's detail begins with "blur model: "
      notes += std::string("; ") + what +
               (grid->found ? "blur model " + std::to_string(sigmas) + " sigma off the prediction" : grid->detail);
    return false;
  };
  auto done = [&](NodeGrid grid) {
    grid.times = times;
    return grid;
  };
  const bool model_first = finder.blurCallsForModel(prediction);
  if (model_first) {
    // Smeared over most of a pitch, the cells run into bands: the whole smeared sticker is fitted first
    // (a lattice found in the bands can sit a fraction of a pitch off along the travel).
    NodeGrid fitted = finder.fitBlurred(image, prediction);
    if (accepted(&fitted, "")) return done(fitted);
  }
  NodeGrid lattice = finder.verify(image, prediction, camera);
  if (accepted(&lattice, nullptr)) return done(lattice);
  if (!model_first && finder.params().blur_fit_after_lattice && finder.blurCallsForModel(prediction, kBlurFitMaxSmearFactor)) {
    // The smear may be longer than predicted (the exposure assumed too short): the fit measures its length.
    NodeGrid fitted = finder.fitBlurred(image, prediction);
    if (fitted.found && !finder.fittedSmearCallsForModel(prediction, fitted)) {
      fitted.found = false;
      fitted.detail = "blur model: its smear (" + std::to_string(fitted.smear_factor) + " x the predicted) is too short for it";
    }
    if (accepted(&fitted, "after the lattice, ")) return done(fitted);
  }
  // The lattice's answer stands, with the notes of every try.
  if (lattice.found) {
    lattice.found = false;
    lattice.reason = FailureReason::kNoGrid;
    lattice.detail = "the verified grid lies " + std::to_string(sigmas) + " sigma off the prediction";
  }
  lattice.detail += notes;
  return done(lattice);
}

}  // namespace ground_node_localization
