// A person walking a warehouse with the camera on the lower back, and the drifting visual
// odometry of the vest (ROS-free).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "ground_node_localization/sim/geometry.h"
#include "ground_node_localization/sim/renderer.h"
#include "ground_node_localization/sim/warehouse.h"

namespace ground_node_localization {
namespace sim {

/// The true mount vest -> down_camera_optical (ground-node.md, "Reference device"): the camera
/// `back_offset_m` behind the vest origin, looking backwards, `tilt_rad` below horizontal; the
/// bottom of the image is the floor nearest the wearer.
Pose referenceMount(double tilt_rad = 50.0 * M_PI / 180.0, double back_offset_m = 0.06);

enum class Activity { kStand, kWalk, kWalkBackward, kCrouch };
const char* activityName(Activity activity);

/// One stretch of a walk.
struct ActivitySpan {
  Activity kind = Activity::kStand;
  double duration_s = 1.0;
  double speed_mps = 0.0;      ///< walking speed (walks only)
  double turn_rad = 0.0;       ///< turn in place while standing
};

/// A named kind of walk: what the wearer does and in what light (interface.md's scenarios).
struct Scenario {
  std::string name;
  std::string description;
  ImagingConditions conditions;
  double sway_scale = 1.0;     ///< uncontrolled body motion, relative
  /// Appends activities (after the initial stand) until `duration_s` is covered.
  std::vector<ActivitySpan> activities(double duration_s, std::uint64_t seed) const;
};

/// slow, fast, backward, crouch, standing, lowlight, mixed.
std::vector<std::string> scenarioNames();
/// Throws std::invalid_argument naming the known scenarios.
Scenario scenarioByName(const std::string& name);

struct WalkOptions {
  double duration_s = 30.0;
  double start_stand_s = 2.0;         ///< every walk starts standing still over a readable node
  double standing_height_m = 1.0;     ///< vest origin (= optical centre height, about)
  double crouch_height_m = 0.62;
  double crouch_lean_rad = 22.0 * M_PI / 180.0;  ///< torso pitched forward while crouching
  Pose mount = referenceMount();
};

/// The true motion of the vest: aisle routes, speeds, turns, crouching, gait bob, sway and
/// torso oscillation, all deterministic from the seed.
class Walk {
 public:
  Walk(const Warehouse& warehouse, const Scenario& scenario, const WalkOptions& options, std::uint64_t seed);

  /// True pose of the vest in the map at time `t_s` (0 = start; clamped to the walk).
  Pose vestInMap(double t_s) const;
  /// True pose of the camera's optical frame in the map.
  Pose cameraInMap(double t_s) const { return vestInMap(t_s) * options_.mount; }
  Activity activityAt(double t_s) const;
  double speedAt(double t_s) const;
  double duration() const { return options_.duration_s; }
  /// The node the walk starts over.
  long long startNodeId() const { return start_node_id_; }
  /// The wearer's two shoes at `t_s` as the down camera sees them (simulate --occluders), flat on
  /// the floor: planted while in stance, swinging between; the trailing foot's toe-off and heel
  /// flick reach into the bottom of the view in a brisk walk. Shoe size, shade and gait from the
  /// walk's seed on a stream of their own (the walk itself is unchanged).
  std::vector<FloorOccluder> feetAt(double t_s) const;
  const WalkOptions& options() const { return options_; }

 private:
  struct Sample {
    double x, y, heading, height, lean, phase, gait, speed;
    Activity activity;
  };
  struct Wobble {
    double amplitude, frequency_hz, phase;
  };
  std::vector<Sample> samples_;
  double dt_ = 0.005;
  WalkOptions options_;
  long long start_node_id_ = 0;
  std::vector<Wobble> wobble_[4], standing_wobble_[4];  // roll, pitch, yaw, height
  struct Shoes {
    double length_m = 0.28, width_m = 0.10, albedo = 0.08, toe_out_rad = 0.12, half_spacing_m = 0.08;
    std::uint32_t texture_key = 0;
  } shoes_;
};

struct OdometryOptions {
  double rate_hz = 30.0;
  double scale_error = 0.02;                              ///< |travelled_vo / travelled - 1|
  double heading_random_walk = 0.3 * M_PI / 180.0;        ///< rad / sqrt(s)
  /// Error of the reported roll and pitch (the gravity estimate), each axis, radians (1 sigma): a
  /// first-order Gauss-Markov process with tilt_error_time_s, as a VIO's drifts. It tilts the reported
  /// orientation only; the position integrates the true increments. The Localizer's tilt prior and the
  /// tracker assume 0.003 rad (odometry_tilt_sigma, tilt_sigma_rad).
  double tilt_error_sigma_rad = 0.003;
  double tilt_error_time_s = 10.0;                        ///< its correlation time, seconds
};

struct OdometrySample {
  double t_s = 0;
  Pose odom_to_vest;           ///< T_odom_vest
  cv::Vec3d linear_velocity;   ///< vest frame, m/s
  cv::Vec3d angular_velocity;  ///< vest frame, rad/s
};

/// Visual odometry of the vest: the true increments with a constant scale error (exactly
/// +-scale_error, sign from the seed), a heading random walk, and a slowly varying roll and pitch
/// error in the reported orientation. odom starts at the vest's true pose with x = y = yaw = 0.
std::vector<OdometrySample> simulateOdometry(const Walk& walk, const OdometryOptions& options, std::uint64_t seed,
                                             double* scale_factor = nullptr);

/// A planted misread chosen along a walk (simulate --plant-misreads; Warehouse::plantMisread).
struct PlantedMisread {
  long long true_id = 0;     ///< the node (its place and its id in the map)
  long long shown_id = 0;    ///< the id printed in all its codes: another node of the map
  double first_whole_s = 0;  ///< mid-exposure time of the first frame that shows it whole
  int whole_frames = 0;      ///< frames that show it whole
};

struct PlantOptions {
  int count = 0;               ///< nodes to plant
  double skip_first_s = 3.0;   ///< a node seen whole before this (the start node) is never planted
  double min_distance_m = 5.0; ///< from the planted node to the node whose id it shows
  int min_whole_frames = 2;    ///< preferred; relaxed to 1 when too few nodes qualify
};

/// Chooses `options.count` nodes that the camera sees whole in the frames of `walk` (exposures
/// starting at `frame_starts`, `exposure_s` long), none seen whole before `skip_first_s`,
/// spread over the walk (one from the middle half of each of `count` consecutive groups of the
/// candidates in the order they first come into view), each showing the id of a node at least `min_distance_m`
/// away that is neither planted nor shown elsewhere. Deterministic from the seed; sorted by
/// `first_whole_s`. Throws std::runtime_error when fewer nodes qualify. Plants nothing: the
/// caller passes each to Warehouse::plantMisread before rendering.
std::vector<PlantedMisread> choosePlantedMisreads(const Renderer& renderer, const Walk& walk,
                                                  const std::vector<double>& frame_starts, double exposure_s,
                                                  const PlantOptions& options, std::uint64_t seed);

/// Planted stickers that agree on one wrong relocation (simulate --plant-misreads K
/// --plant-offset DX,DY): `count` nodes seen whole one after another (in the order they first come
/// into view, none before `options.skip_first_s`, each in at least `options.min_whole_frames`
/// frames), each printing the id of the map node nearest to its own place shifted by
/// (offset_x_m, offset_y_m) (within `match_m` of that point, not itself planted or shown). Two of
/// them read alike say "the wearer is DX, DY from where the odometry thinks": a consistent wrong
/// relocation, unlike --plant-misreads' unrelated distant ids. The run starts at the candidate a
/// third of the way into the walk (the estimate has settled; the walk goes on after them).
/// Deterministic (no random draw); sorted by `first_whole_s`. Throws std::runtime_error when no
/// `count` consecutive candidates have a node at the offset.
std::vector<PlantedMisread> choosePlantedOffset(const Renderer& renderer, const Walk& walk,
                                                const std::vector<double>& frame_starts, double exposure_s,
                                                const PlantOptions& options, double offset_x_m, double offset_y_m,
                                                double match_m = 0.3);

/// A planted start (simulate --plant-start): the node the walk starts over (Walk::startNodeId(),
/// else the first the camera sees whole) prints the id of a node at least `options.min_distance_m` away (drawn from the
/// seed, not in `excluded`). Throws std::runtime_error when the walk shows no node whole.
PlantedMisread choosePlantedStart(const Renderer& renderer, const Walk& walk, const std::vector<double>& frame_starts,
                                  double exposure_s, const PlantOptions& options, const std::vector<long long>& excluded,
                                  std::uint64_t seed);

/// The id of a node of `map` at least `min_distance_m` from node `true_id` and not in
/// `excluded`, drawn from `seed`; throws std::runtime_error when there is none.
long long distantNodeId(const NodeMap& map, long long true_id, double min_distance_m,
                        const std::vector<long long>& excluded, std::uint64_t seed);

}  // namespace sim
}  // namespace ground_node_localization
