// A rendered simulator walk for the tracking gtests (test_node_tracker, test_joint_pnp): the warehouse,
// its surveyed map, the reference camera with its calibration perturbed as a real one is, the walk and
// its drifting odometry; and a prediction anchor drawn around the truth.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "ground_node_localization/node_tracker.h"
#include "ground_node_localization/sim/renderer.h"
#include "ground_node_localization/sim/walker.h"
#include "ground_node_localization/sim/warehouse.h"

namespace ground_node_localization {
namespace test_support {

struct RenderedWalk {
  RenderedWalk(const std::string& scenario_name, std::uint64_t seed, double duration_s,
               const sim::WarehouseOptions& world = sim::WarehouseOptions())
      : warehouse(std::make_shared<sim::Warehouse>(world, model, seed)),
        surveyed(warehouse->surveyedMap()),
        optics(sim::CameraIntrinsics::referenceDevice()),
        camera(sim::toCalibration(sim::perturbCalibration(optics, sim::CalibrationError(), seed))),
        renderer(warehouse, optics),
        options(withDuration(duration_s)),
        scenario(sim::scenarioByName(scenario_name)),
        walk(*warehouse, scenario, options, seed),
        vo(sim::simulateOdometry(walk, sim::OdometryOptions(), seed)) {}

  static sim::WalkOptions withDuration(double duration_s) {
    sim::WalkOptions o;
    o.duration_s = duration_s;
    return o;
  }

  /// A trusted anchor at odometry sample `anchor`: the vest's true pose plus (dx_m, dy_m, dyaw_rad), with
  /// the covariance of sigma_m and yaw_sigma_rad.
  TrackState anchorAt(std::size_t anchor, double dx_m, double dy_m, double dyaw_rad, double sigma_m,
                      double yaw_sigma_rad) const {
    const sim::Pose vest = walk.vestInMap(vo[anchor].t_s);
    const Pose odom = sim::toCorePose(vo[anchor].odom_to_vest);
    TrackState state;
    state.trusted = true;
    state.anchor_stamp_s = vo[anchor].t_s;
    state.anchor_base_in_map = {vest.t[0] + dx_m, vest.t[1] + dy_m, vest.yaw() + dyaw_rad};
    state.anchor_covariance =
        cv::Matx33d::diag({sigma_m * sigma_m, sigma_m * sigma_m, yaw_sigma_rad * yaw_sigma_rad});
    state.anchor_base_in_odom = Pose2D::fromPose(odom);
    state.odom_origin_z_m = vest.t[2] - odom.translation[2];
    state.anchor_odom_z_m = odom.translation[2];
    return state;
  }

  const NodeModel model;
  std::shared_ptr<sim::Warehouse> warehouse;
  const NodeMap surveyed;
  const sim::CameraIntrinsics optics;
  const CameraModel camera;
  const sim::Renderer renderer;
  const sim::WalkOptions options;
  const sim::Scenario scenario;
  const sim::Walk walk;
  const std::vector<sim::OdometrySample> vo;
};

}  // namespace test_support
}  // namespace ground_node_localization
