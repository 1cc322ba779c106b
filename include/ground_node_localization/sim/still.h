// Still images of one ground node with their ground truth: the simulator's API for the
// pipeline's unit tests (ROS-free).
//
// Usage:
//   namespace sim = ground_node_localization::sim;
//   sim::StillRequest request;                       // reference device, spec node, 500 lux
//   request.camera_in_node = sim::cameraViewingNode(1.3, 50 * M_PI / 180, 0.4);  // 1.3 m away
//   request.linear_velocity = {0.8, 0, 0};           // m/s in the node frame: motion blur
//   request.conditions.noise = false;                 // or keep the sensor noise
//   sim::Still still = sim::renderStill(request);
//   still.image;                                      // CV_8UC1, raw (distorted) pixels
//   still.truth.cell_centres;                         // 9 true cell centres, raw pixels
//   still.truth.camera_in_node;                       // true optical frame in the node frame
//   still.calibrated;                                 // the camera_info a user would have
//   still.true_optics;                                // what rendered the image
// The node frame is the map frame unless request.node_in_map says otherwise. The same request
// gives the same bytes.
#pragma once

#include <array>
#include <cmath>
#include <cstdint>

#include <opencv2/core.hpp>

#include "ground_node_localization/node_map.h"
#include "ground_node_localization/node_model.h"
#include "ground_node_localization/sim/geometry.h"
#include "ground_node_localization/sim/renderer.h"

namespace ground_node_localization {
namespace sim {

struct StillRequest {
  NodeModel model;
  GroundNode node_in_map{12345, 0.0, 0.0, 0.0};  ///< id, position and heading of the node
  Pose camera_in_node = Pose::fromXyzRpy(0, 0, 1, M_PI, 0, 0);  ///< optical frame, mid-exposure
  cv::Vec3d linear_velocity{0, 0, 0};   ///< of the camera during the exposure, m/s, node frame
  cv::Vec3d angular_velocity{0, 0, 0};  ///< of the camera during the exposure, rad/s, optical frame
  double neighbour_spacing_m = 0.0;     ///< > 0: further nodes on a grid of this pitch around it
  CameraIntrinsics optics = CameraIntrinsics::referenceDevice();
  CalibrationError calibration_error;   ///< of `calibrated` against `optics` (0 allowed)
  ImagingConditions conditions;
  FloorStyle floor;
  std::uint64_t seed = 1;               ///< floor, sticker wear, neighbour ids, noise
};

struct StillTruth {
  bool has_node = false;       ///< the requested node is at least partly in view
  bool whole = false;          ///< all four sticker corners inside the image
  long long node_id = 0;
  Pose camera_in_node;         ///< true optical frame in the node frame, mid-exposure
  Pose camera_in_map;
  std::array<cv::Vec2d, 9> cell_centres;     ///< raw pixels, cell order 0..8
  std::array<cv::Vec2d, 4> sticker_corners;  ///< raw pixels
  int rotation = 0;            ///< interface.md's r
  double code_px = 0;          ///< mean side of a code, pixels
  double blur_px = 0;          ///< travel of the node centre during the exposure, pixels
};

struct Still {
  cv::Mat image;                  ///< CV_8UC1
  StillTruth truth;
  CameraIntrinsics true_optics;   ///< the optics that rendered the image
  CameraIntrinsics calibrated;    ///< the calibration (camera_info) a user would have
  int sub_exposures = 1;
};

Still renderStill(const StillRequest& request);

/// Optical-frame pose with the optical axis from `eye` to `target`, image x horizontal (bottom
/// of the image towards the floor), then rolled by `roll_rad` about the axis.
Pose cameraLookingAt(const cv::Vec3d& eye, const cv::Vec3d& target, double roll_rad = 0.0);
/// A camera `distance_m` from the node origin along its optical axis, `tilt_rad` below
/// horizontal, looking along azimuth `azimuth_rad` (about +z of the node frame), rolled.
Pose cameraViewingNode(double distance_m, double tilt_rad, double azimuth_rad, double roll_rad = 0.0);

/// Exposure path of a camera moving at constant velocity through `mid` (see StillRequest).
ExposurePath constantVelocityPath(const Pose& mid_in_map, const cv::Vec3d& linear_velocity_map,
                                  const cv::Vec3d& angular_velocity_camera, double exposure_s);

}  // namespace sim
}  // namespace ground_node_localization
