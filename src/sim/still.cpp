#include "ground_node_localization/sim/still.h"

#include <cmath>
#include <memory>
#include <random>
#include <unordered_set>

namespace ground_node_localization {
namespace sim {

Pose cameraLookingAt(const cv::Vec3d& eye, const cv::Vec3d& target, double roll_rad) {
  const cv::Vec3d z = cv::normalize(target - eye);
  cv::Vec3d x = z.cross(cv::Vec3d(0, 0, 1));
  if (cv::norm(x) < 1e-9) x = cv::Vec3d(1, 0, 0);  // straight down: any horizontal x
  x = cv::normalize(x);
  const cv::Vec3d y = z.cross(x);
  Pose pose;
  pose.t = eye;
  for (int i = 0; i < 3; ++i) pose.R(i, 0) = x[i], pose.R(i, 1) = y[i], pose.R(i, 2) = z[i];
  if (roll_rad != 0) pose.R = pose.R * Pose::axisAngle({0, 0, 1}, roll_rad);
  return pose;
}

Pose cameraViewingNode(double distance_m, double tilt_rad, double azimuth_rad, double roll_rad) {
  const cv::Vec3d forward(std::cos(azimuth_rad) * std::cos(tilt_rad), std::sin(azimuth_rad) * std::cos(tilt_rad),
                          -std::sin(tilt_rad));
  return cameraLookingAt(-distance_m * forward, cv::Vec3d(0, 0, 0), roll_rad);
}

ExposurePath constantVelocityPath(const Pose& mid, const cv::Vec3d& v, const cv::Vec3d& w, double exposure_s) {
  return [mid, v, w, exposure_s](double fraction) {
    const double dt = (fraction - 0.5) * exposure_s;
    Pose pose = mid;
    pose.t += v * dt;
    const double angle = cv::norm(w) * dt;
    if (angle != 0) pose.R = mid.R * Pose::axisAngle(w, angle);
    return pose;
  };
}

Still renderStill(const StillRequest& request) {
  std::vector<GroundNode> nodes{request.node_in_map};
  if (request.neighbour_spacing_m > 0) {
    std::mt19937_64 rng(mixSeed(request.seed, 0x4e1b));
    std::unordered_set<long long> used{request.node_in_map.id};
    std::uniform_int_distribution<long long> id_draw(1, request.model.maxId());
    const double c = std::cos(request.node_in_map.yaw), s = std::sin(request.node_in_map.yaw);
    for (int i = -3; i <= 3; ++i) {
      for (int j = -3; j <= 3; ++j) {
        if (i == 0 && j == 0) continue;
        GroundNode n;
        do n.id = id_draw(rng);
        while (!used.insert(n.id).second);
        const double dx = i * request.neighbour_spacing_m, dy = j * request.neighbour_spacing_m;
        n.x = request.node_in_map.x + c * dx - s * dy;
        n.y = request.node_in_map.y + s * dx + c * dy;
        n.yaw = request.node_in_map.yaw + M_PI / 2 * static_cast<int>(rng() % 4);
        nodes.push_back(n);
      }
    }
  }
  auto warehouse = std::make_shared<Warehouse>(nodes, request.model, request.seed);
  const Renderer renderer(warehouse, request.optics, request.floor);
  const Pose node_in_map =
      Pose::fromXyzRpy(request.node_in_map.x, request.node_in_map.y, 0, 0, 0, request.node_in_map.yaw);
  const Pose camera_in_map = node_in_map * request.camera_in_node;
  const ExposurePath path = constantVelocityPath(camera_in_map, node_in_map.R * request.linear_velocity,
                                                 request.angular_velocity, request.conditions.exposure_ms * 1e-3);
  RenderedFrame frame = renderer.render(path, request.conditions, mixSeed(request.seed, 0xf4a3e));
  Still still;
  still.image = frame.image;
  still.sub_exposures = frame.sub_exposures;
  still.true_optics = request.optics;
  still.calibrated = perturbCalibration(request.optics, request.calibration_error, request.seed);
  still.truth.node_id = request.node_in_map.id;
  still.truth.camera_in_node = request.camera_in_node;
  still.truth.camera_in_map = camera_in_map;
  for (const NodeInView& view : frame.nodes) {
    if (view.id != request.node_in_map.id) continue;
    still.truth.has_node = true;
    still.truth.whole = view.whole;
    still.truth.cell_centres = view.cell_centres;
    still.truth.sticker_corners = view.sticker_corners;
    still.truth.rotation = view.rotation;
    still.truth.code_px = view.code_px;
    still.truth.blur_px = view.blur_px;
  }
  return still;
}

}  // namespace sim
}  // namespace ground_node_localization
