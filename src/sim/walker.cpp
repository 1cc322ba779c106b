#include "ground_node_localization/sim/walker.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <random>
#include <stdexcept>
#include <string>

namespace ground_node_localization {
namespace sim {

namespace {
constexpr double kDeg = M_PI / 180.0;

double approach(double value, double target, double max_step) {
  return value + std::max(-max_step, std::min(max_step, target - value));
}
}  // namespace

Pose referenceMount(double tilt_rad, double back_offset_m) {
  const double c = std::cos(tilt_rad), s = std::sin(tilt_rad);
  Pose mount;
  // Columns: the optical x (image right), y (image down), z (optical axis) in the vest frame.
  mount.R = cv::Matx33d(0, s, -c,  //
                        1, 0, 0,   //
                        0, -c, -s);
  mount.t = cv::Vec3d(-back_offset_m, 0, 0);
  return mount;
}

const char* activityName(Activity activity) {
  switch (activity) {
    case Activity::kStand: return "stand";
    case Activity::kWalk: return "walk";
    case Activity::kWalkBackward: return "walk_backward";
    case Activity::kCrouch: return "crouch";
  }
  return "?";
}

std::vector<std::string> scenarioNames() {
  return {"slow", "fast", "backward", "crouch", "standing", "lowlight", "mixed"};
}

Scenario scenarioByName(const std::string& name) {
  Scenario s;
  s.name = name;
  // Warehouse light (about 500 lux) with a short exposure; low light (160 lux, the paper's
  // hardest recording) needs a long exposure and a high gain.
  ImagingConditions normal;
  normal.illuminance_lux = 500;
  normal.exposure_ms = 4.0;
  ImagingConditions low = normal;
  low.illuminance_lux = 160;
  low.exposure_ms = 10.0;
  if (name == "slow") {
    s.description = "slow walk (0.5-0.9 m/s) through the aisles, short stops and turns, 500 lux";
    s.conditions = normal;
  } else if (name == "fast") {
    s.description = "fast walk (1.5-2.0 m/s), 500 lux";
    s.conditions = normal;
    s.sway_scale = 1.4;
  } else if (name == "backward") {
    s.description = "walking backwards (0.4-0.8 m/s) with short forward stretches, 500 lux";
    s.conditions = normal;
  } else if (name == "crouch") {
    s.description = "short walks, then crouching between the racks, 500 lux";
    s.conditions = normal;
  } else if (name == "standing") {
    s.description = "standing still with body sway and slow turns, the odd step, 500 lux";
    s.conditions = normal;
    s.sway_scale = 0.6;
  } else if (name == "lowlight") {
    s.description = "normal walk (0.8-1.3 m/s) at 160 lux: 10 ms exposure, high gain";
    s.conditions = low;
  } else if (name == "mixed") {
    s.description = "fast walking alternating with crouching, 160 lux (the paper's hardest recording)";
    s.conditions = low;
    s.sway_scale = 1.4;
  } else {
    std::string known;
    for (const std::string& n : scenarioNames()) known += (known.empty() ? "" : ", ") + n;
    throw std::invalid_argument("unknown scenario '" + name + "' (known: " + known + ")");
  }
  return s;
}

std::vector<ActivitySpan> Scenario::activities(double duration_s, std::uint64_t seed) const {
  std::mt19937_64 rng(mixSeed(seed, 0xac71));
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const auto range = [&](double a, double b) { return a + (b - a) * u(rng); };
  const auto turn = [&]() { return (u(rng) < 0.5 ? -1 : 1) * range(0.5, 2.0); };
  std::vector<ActivitySpan> out;
  double total = 0;
  const auto add = [&](Activity kind, double duration, double speed = 0, double turn_rad = 0) {
    out.push_back({kind, duration, speed, turn_rad});
    total += duration;
  };
  while (total < duration_s) {
    if (name == "slow") {
      add(Activity::kWalk, range(5, 14), range(0.5, 0.9));
      if (u(rng) < 0.5) add(Activity::kStand, range(1, 3), 0, u(rng) < 0.4 ? turn() : 0);
    } else if (name == "fast") {
      add(Activity::kWalk, range(6, 16), range(1.5, 2.0));
      if (u(rng) < 0.3) add(Activity::kStand, range(0.5, 1.5));
    } else if (name == "backward") {
      add(Activity::kWalkBackward, range(4, 10), range(0.4, 0.8));
      if (u(rng) < 0.4) add(Activity::kWalk, range(2, 4), range(0.6, 1.0));
      else add(Activity::kStand, range(0.5, 1.5));
    } else if (name == "crouch") {
      add(Activity::kWalk, range(3, 7), range(0.6, 1.0));
      add(Activity::kCrouch, range(3, 7));
    } else if (name == "standing") {
      add(Activity::kStand, range(6, 15), 0, u(rng) < 0.5 ? 0.5 * turn() : 0);
      if (u(rng) < 0.5) add(Activity::kWalk, range(1, 2.5), range(0.3, 0.5));
    } else if (name == "lowlight") {
      add(Activity::kWalk, range(6, 14), range(0.8, 1.3));
      if (u(rng) < 0.4) add(Activity::kStand, range(1, 3), 0, u(rng) < 0.4 ? turn() : 0);
    } else {  // mixed
      add(Activity::kWalk, range(4, 8), range(1.5, 2.0));
      add(Activity::kCrouch, range(3, 5));
    }
  }
  return out;
}

Walk::Walk(const Warehouse& warehouse, const Scenario& scenario, const WalkOptions& options, std::uint64_t seed)
    : options_(options) {
  if (!(options.duration_s > 0)) throw std::invalid_argument("walk: duration must be > 0");
  std::mt19937_64 rng(mixSeed(seed, 0x3a1c));
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const std::vector<double>& xs = warehouse.aisleXs();
  const std::vector<double>& ys = warehouse.aisleYs();

  // Start: standing still over a node on a cross aisle (along x), the node in the image centre.
  std::vector<GroundNode> starts;
  for (const GroundNode& n : warehouse.aisleNodes()) {
    bool on_row = ys.empty();
    for (double y : ys) on_row |= std::abs(n.y - y) < 0.1;
    const bool room = xs.size() < 2 || (n.x > xs.front() + 2.5 && n.x < xs.back() - 2.5);
    if (on_row && room) starts.push_back(n);
  }
  if (starts.empty()) starts = warehouse.aisleNodes();
  if (starts.empty()) throw std::invalid_argument("walk: the warehouse has no node to start over");
  const GroundNode start = starts[rng() % starts.size()];
  start_node_id_ = start.id;
  const double camera_height = options.standing_height_m + options.mount.t[2];
  const cv::Vec3d axis = options.mount.R * cv::Vec3d(0, 0, 1);  // optical axis in the vest frame
  const double look_back = camera_height * std::hypot(axis[0], axis[1]) / -axis[2] - options.mount.t[0];
  double heading = (u(rng) < 0.5) ? 0.0 : M_PI;
  if (xs.size() >= 2) {
    // Face the longer way along the aisle.
    heading = (xs.back() - start.x > start.x - xs.front()) ? 0.0 : M_PI;
  }
  double x = start.x + look_back * std::cos(heading) + 0.03 * (2 * u(rng) - 1);
  double y = start.y + look_back * std::sin(heading) + 0.03 * (2 * u(rng) - 1);

  // Route: aisle intersections, a random walk on the aisle grid; the wearer keeps a personal
  // lateral offset from the centre line.
  const double row_y = y;
  std::vector<cv::Vec2d> route;
  int ix = -1, iy = -1, dir_x = std::cos(heading) > 0 ? 1 : -1, dir_y = 0;
  if (!xs.empty() && !ys.empty()) {
    iy = 0;
    for (std::size_t j = 0; j < ys.size(); ++j)
      if (std::abs(ys[j] - row_y) < std::abs(ys[iy] - row_y)) iy = static_cast<int>(j);
    ix = dir_x > 0 ? 0 : static_cast<int>(xs.size()) - 1;
    for (std::size_t i = 0; i < xs.size(); ++i) {
      const int k = dir_x > 0 ? static_cast<int>(i) : static_cast<int>(xs.size() - 1 - i);
      if ((xs[k] - x) * dir_x > 0.5) {
        ix = k;
        break;
      }
    }
  }
  const auto extendRoute = [&]() {
    if (ix < 0) {  // no aisles: straight on
      const cv::Vec2d last = route.empty() ? cv::Vec2d(x, y) : route.back();
      route.push_back(last + cv::Vec2d(std::cos(heading), std::sin(heading)) * 5.0);
      return;
    }
    route.push_back({xs[ix] + 0.12 * (2 * u(rng) - 1), ys[iy] + 0.12 * (2 * u(rng) - 1)});
    // Next intersection: any neighbour but the way back, unless it is a dead end.
    std::vector<std::pair<int, int>> options_xy;
    for (const auto& d : {std::make_pair(1, 0), std::make_pair(-1, 0), std::make_pair(0, 1), std::make_pair(0, -1)}) {
      const int nx = ix + d.first, ny = iy + d.second;
      if (nx < 0 || ny < 0 || nx >= static_cast<int>(xs.size()) || ny >= static_cast<int>(ys.size())) continue;
      if (d.first == -dir_x && d.second == -dir_y && (dir_x != 0 || dir_y != 0)) continue;
      options_xy.push_back(d);
    }
    if (options_xy.empty()) options_xy.push_back({-dir_x, -dir_y});
    // Prefer going straight (people walk long aisles).
    std::pair<int, int> pick = options_xy[rng() % options_xy.size()];
    for (const auto& d : options_xy)
      if (d.first == dir_x && d.second == dir_y && u(rng) < 0.5) pick = d;
    dir_x = pick.first, dir_y = pick.second;
    ix += dir_x, iy += dir_y;
  };
  extendRoute();
  extendRoute();

  std::vector<ActivitySpan> spans{{Activity::kStand, options.start_stand_s, 0, 0}};
  for (const ActivitySpan& span : scenario.activities(options.duration_s, seed)) spans.push_back(span);

  double speed = 0, height = options.standing_height_m, lean = 0, phase = 0, gait = 0;
  std::size_t next = 0;
  const double end_time = options.duration_s + 1.0;
  double t = 0, span_start = 0;
  std::size_t span_index = 0;
  const double dt = dt_;
  while (t <= end_time) {
    while (span_index + 1 < spans.size() && t >= span_start + spans[span_index].duration_s) {
      span_start += spans[span_index].duration_s;
      ++span_index;
    }
    const ActivitySpan& span = spans[span_index];
    const double span_left = span_start + span.duration_s - t;
    const bool walking = span.kind == Activity::kWalk || span.kind == Activity::kWalkBackward;
    double target_speed = walking ? span.speed_mps : 0.0;
    // Towards the next waypoint; slow down before sharp corners.
    while (next + 1 >= route.size()) extendRoute();
    cv::Vec2d to_next = route[next] - cv::Vec2d(x, y);
    double distance = cv::norm(to_next);
    const cv::Vec2d after = route[next + 1] - route[next];
    const double corner =
        std::abs(std::remainder(std::atan2(after[1], after[0]) - std::atan2(to_next[1], to_next[0]), 2 * M_PI));
    if (corner > 0.5 && distance < 1.5) target_speed = std::min(target_speed, 0.5 + 0.5 * distance);
    speed = approach(speed, target_speed, (target_speed > speed ? 1.2 : 1.8) * dt);
    double step = speed * dt;
    while (step > 0 && distance <= step) {
      x = route[next][0], y = route[next][1];
      step -= distance;
      ++next;
      while (next + 1 >= route.size()) extendRoute();
      to_next = route[next] - cv::Vec2d(x, y);
      distance = cv::norm(to_next);
    }
    if (step > 0 && distance > 1e-9) {
      x += to_next[0] / distance * step;
      y += to_next[1] / distance * step;
    }
    const double motion_heading = std::atan2(to_next[1], to_next[0]);
    double target_heading = heading;
    if (span.kind == Activity::kWalk && speed > 0.05) target_heading = motion_heading;
    if (span.kind == Activity::kWalkBackward && speed > 0.02) target_heading = motion_heading + M_PI;
    double heading_rate = 2.0;  // rad/s, a body turn
    if (!walking && span.turn_rad != 0) {
      target_heading = heading + (span.turn_rad > 0 ? 1 : -1);
      heading_rate = std::abs(span.turn_rad) / std::max(0.5, span.duration_s - 0.5);
      if (span_left < 0.5) heading_rate = 0;
    }
    const double heading_error = std::remainder(target_heading - heading, 2 * M_PI);
    heading += std::max(-heading_rate * dt, std::min(heading_rate * dt, heading_error));
    // Crouch once stopped; stand up during the last second.
    const bool crouched = span.kind == Activity::kCrouch && speed < 0.1 && span_left > 1.0;
    height = approach(height, crouched ? options.crouch_height_m : options.standing_height_m, 0.45 * dt);
    lean = approach(lean, crouched ? options.crouch_lean_rad : 0.0, 0.4 * dt);
    const double gait_target = std::min(1.7, speed / 1.2);
    gait += (gait_target - gait) * std::min(1.0, dt / 0.3);
    if (speed > 0.02) phase += 2 * M_PI * 0.5 * (1.4 + 0.45 * speed) * dt;
    samples_.push_back({x, y, heading, height, lean, phase, gait, speed, span.kind});
    t += dt;
  }
  // Uncontrolled body motion: a few incommensurate sinusoids per channel; slow sway when
  // standing, quicker jolts when walking (blended by the gait amplitude).
  const double amplitudes[4] = {1.0 * kDeg, 1.0 * kDeg, 1.5 * kDeg, 0.006};
  for (int channel = 0; channel < 4; ++channel) {
    for (int k = 0; k < 3; ++k) {
      wobble_[channel].push_back({scenario.sway_scale * amplitudes[channel] * (0.5 + u(rng)) / 1.5,
                                  0.5 + 2.0 * u(rng), 2 * M_PI * u(rng)});
      standing_wobble_[channel].push_back({scenario.sway_scale * 0.5 * amplitudes[channel] * (0.5 + u(rng)) / 1.5,
                                           0.08 + 0.5 * u(rng), 2 * M_PI * u(rng)});
    }
  }
  // The shoes draw from a stream of their own: every draw above stays as it was.
  std::mt19937_64 shoe_rng(mixSeed(seed, 0xf0075));
  std::uniform_real_distribution<double> shoe_u(0.0, 1.0);
  shoes_.length_m = 0.26 + 0.04 * shoe_u(shoe_rng);
  shoes_.width_m = 0.095 + 0.015 * shoe_u(shoe_rng);
  shoes_.albedo = 0.05 + 0.07 * shoe_u(shoe_rng);  // dark safety shoes
  shoes_.toe_out_rad = (4 + 6 * shoe_u(shoe_rng)) * kDeg;
  shoes_.half_spacing_m = 0.07 + 0.03 * shoe_u(shoe_rng);
  shoes_.texture_key = static_cast<std::uint32_t>(shoe_rng());
}

std::vector<FloorOccluder> Walk::feetAt(double t_s) const {
  const double position = std::max(0.0, std::min(t_s / dt_, static_cast<double>(samples_.size() - 1)));
  const std::size_t i = std::min(static_cast<std::size_t>(position), samples_.size() - 2);
  const double f = position - i;
  const Sample& a = samples_[i];
  const Sample& b = samples_[i + 1];
  const double x = a.x + (b.x - a.x) * f, y = a.y + (b.y - a.y) * f;
  const double heading = a.heading + std::remainder(b.heading - a.heading, 2 * M_PI) * f;
  const double phase = a.phase + (b.phase - a.phase) * f, gait = a.gait + (b.gait - a.gait) * f;
  const double speed = a.speed + (b.speed - a.speed) * f;
  const double c = std::cos(heading), s = std::sin(heading);
  // Signed speed along the body's heading: negative when walking backwards.
  const double along_speed = ((b.x - a.x) * c + (b.y - a.y) * s) / dt_;
  // One stride (two steps) per 2 pi of phase (the rate vestInMap's gait uses); 60 % stance.
  constexpr double kStance = 0.6;
  const double stride_s = 1.0 / (0.5 * (1.4 + 0.45 * speed));
  const double reach = 0.5 * kStance * along_speed * stride_s;  // ankle ahead of the hip at heel strike
  // Early swing: the heel flicks up behind, and a lifted foot shows on the floor further back.
  const double flick = 0.45 * std::min(1.0, gait) * (along_speed >= 0 ? 1.0 : -1.0);
  std::vector<FloorOccluder> feet;
  for (int side = 0; side < 2; ++side) {
    const double u = std::fmod(phase / (2 * M_PI) + 0.5 * side, 1.0);
    double ankle = 0;  // along the heading from the vest origin
    if (u < kStance) {
      ankle = reach * (1 - 2 * u / kStance);  // planted: the body passes over it
    } else {
      const double w = (u - kStance) / (1 - kStance);
      ankle = -reach + reach * (1 - std::cos(M_PI * w)) - flick * std::sin(M_PI * w) * (1 - w) / 0.58;
    }
    const double lateral = (side == 0 ? 1 : -1) * shoes_.half_spacing_m;
    const double centre = ankle + 0.2 * shoes_.length_m;  // the ankle sits over the rear of the shoe
    FloorOccluder shoe;
    shoe.kind = FloorOccluder::Kind::kShoe;
    shoe.x = x + c * centre - s * lateral;
    shoe.y = y + s * centre + c * lateral;
    shoe.yaw = heading + (side == 0 ? 1 : -1) * shoes_.toe_out_rad;
    shoe.corner_radius_m = 0.5 * shoes_.width_m;
    shoe.half_length_m = 0.5 * shoes_.length_m - shoe.corner_radius_m;
    shoe.half_width_m = 0;
    shoe.albedo = shoes_.albedo;
    shoe.texture_key = shoes_.texture_key + static_cast<std::uint32_t>(side);
    feet.push_back(shoe);
  }
  return feet;
}

Pose Walk::vestInMap(double t_s) const {
  const double position = std::max(0.0, std::min(t_s / dt_, static_cast<double>(samples_.size() - 1)));
  const std::size_t i = std::min(static_cast<std::size_t>(position), samples_.size() - 2);
  const double f = position - i;
  const Sample& a = samples_[i];
  const Sample& b = samples_[i + 1];
  const auto lerp = [f](double p, double q) { return p + (q - p) * f; };
  const double heading = a.heading + std::remainder(b.heading - a.heading, 2 * M_PI) * f;
  const double gait = lerp(a.gait, b.gait), phase = lerp(a.phase, b.phase);
  double wobble[4] = {0, 0, 0, 0};
  // Crouched people fidget (reach, shift, look around): part of the walking jolts.
  const double crouch_depth = options_.standing_height_m - options_.crouch_height_m + 1e-9;
  const double below_standing = options_.standing_height_m - lerp(a.height, b.height);
  const double crouched = std::min(1.0, std::max(0.0, below_standing / crouch_depth));
  const double moving = std::max(std::min(1.0, gait), 0.6 * crouched);
  for (int channel = 0; channel < 4; ++channel) {
    for (const Wobble& w : wobble_[channel])
      wobble[channel] += moving * w.amplitude * std::sin(2 * M_PI * w.frequency_hz * t_s + w.phase);
    for (const Wobble& w : standing_wobble_[channel])
      wobble[channel] += w.amplitude * std::sin(2 * M_PI * w.frequency_hz * t_s + w.phase);
  }
  // Gait: vertical bob at the step frequency, lateral sway and torso yaw/roll at the stride
  // frequency, pitch nodding at the step frequency.
  const double lateral = 0.018 * gait * std::sin(phase);
  const double z = lerp(a.height, b.height) + 0.022 * gait * std::cos(2 * phase) + wobble[3];
  const double yaw = heading + 3.5 * kDeg * gait * std::sin(phase + 0.4) + wobble[2];
  const double roll = 2.5 * kDeg * gait * std::sin(phase) + wobble[0];
  const double pitch = lerp(a.lean, b.lean) + 1.5 * kDeg * gait * std::sin(2 * phase + 0.8) + wobble[1];
  const double x = lerp(a.x, b.x) - lateral * std::sin(heading);
  const double y = lerp(a.y, b.y) + lateral * std::cos(heading);
  return Pose::fromXyzRpy(x, y, z, roll, pitch, yaw);
}

Activity Walk::activityAt(double t_s) const {
  const std::size_t i = std::min(samples_.size() - 1, static_cast<std::size_t>(std::max(0.0, t_s / dt_)));
  return samples_[i].activity;
}

double Walk::speedAt(double t_s) const {
  const std::size_t i = std::min(samples_.size() - 1, static_cast<std::size_t>(std::max(0.0, t_s / dt_)));
  return samples_[i].speed;
}

std::vector<OdometrySample> simulateOdometry(const Walk& walk, const OdometryOptions& options, std::uint64_t seed,
                                             double* scale_factor) {
  if (!(options.rate_hz > 0)) throw std::invalid_argument("odometry: rate must be > 0");
  std::mt19937_64 rng(mixSeed(seed, 0x0d0));
  std::normal_distribution<double> normal(0.0, 1.0);
  const double scale = 1.0 + ((rng() & 1) ? 1.0 : -1.0) * options.scale_error;
  if (scale_factor) *scale_factor = scale;
  const double dt = 1.0 / options.rate_hz;
  const int count = static_cast<int>(std::floor(walk.duration() * options.rate_hz)) + 1;
  std::vector<OdometrySample> out;
  out.reserve(count);
  Pose previous_truth = walk.vestInMap(0.0);
  // odom starts at the vest with x = y = yaw = 0 (roll, pitch and height are observable).
  const cv::Matx33d& r0 = previous_truth.R;
  Pose odom = Pose::fromXyzRpy(0, 0, previous_truth.t[2], std::atan2(r0(2, 1), r0(2, 2)), -std::asin(r0(2, 0)), 0);
  // The gravity estimate's error (about odom x and y), from a stream of its own: the draws above stay.
  std::mt19937_64 tilt_rng(mixSeed(seed, 0x7117));
  const double tilt_sigma = options.tilt_error_sigma_rad;
  const double tilt_keep = options.tilt_error_time_s > 0 ? std::exp(-dt / options.tilt_error_time_s) : 0.0;
  double tilt_error[2] = {tilt_sigma * normal(tilt_rng), tilt_sigma * normal(tilt_rng)};
  auto reported = [&](const Pose& p) {
    Pose r = p;
    r.R = Pose::axisAngle({1, 0, 0}, tilt_error[0]) * Pose::axisAngle({0, 1, 0}, tilt_error[1]) * p.R;
    return r;
  };
  out.push_back({0.0, reported(odom), {0, 0, 0}, {0, 0, 0}});
  for (int k = 1; k < count; ++k) {
    const double t = k * dt;
    const Pose truth = walk.vestInMap(t);
    const Pose increment = previous_truth.inverse() * truth;
    Pose measured = increment;
    measured.t = increment.t * scale;
    const double heading_error = options.heading_random_walk * std::sqrt(dt) * normal(rng);
    measured.R = increment.R * Pose::axisAngle({0, 0, 1}, heading_error);
    odom = odom * measured;
    for (double& e : tilt_error) e = tilt_keep * e + std::sqrt(1 - tilt_keep * tilt_keep) * tilt_sigma * normal(tilt_rng);
    OdometrySample sample;
    sample.t_s = t;
    sample.odom_to_vest = reported(odom);
    sample.linear_velocity = measured.R.t() * measured.t * (1.0 / dt);  // in the new vest frame
    cv::Vec3d rotation_vector;
    {
      const cv::Matx33d& m = measured.R;
      const double angle = std::acos(std::max(-1.0, std::min(1.0, 0.5 * (m(0, 0) + m(1, 1) + m(2, 2) - 1))));
      const cv::Vec3d axis(m(2, 1) - m(1, 2), m(0, 2) - m(2, 0), m(1, 0) - m(0, 1));
      rotation_vector = angle < 1e-12 ? 0.5 * axis : axis * (angle / (2 * std::sin(angle)));
    }
    sample.angular_velocity = rotation_vector * (1.0 / dt);
    out.push_back(sample);
    previous_truth = truth;
  }
  return out;
}

long long distantNodeId(const NodeMap& map, long long true_id, double min_distance_m,
                        const std::vector<long long>& excluded, std::uint64_t seed) {
  const GroundNode* node = map.find(true_id);
  if (node == nullptr) throw std::runtime_error("node " + std::to_string(true_id) + " is not in the map");
  std::vector<long long> far;
  for (const GroundNode& n : map.nodes())
    if (n.id != true_id && std::hypot(n.x - node->x, n.y - node->y) >= min_distance_m &&
        std::find(excluded.begin(), excluded.end(), n.id) == excluded.end())
      far.push_back(n.id);
  if (far.empty()) {
    char message[160];
    std::snprintf(message, sizeof(message), "no node of the map is %.1f m or more from node %lld", min_distance_m,
                  true_id);
    throw std::runtime_error(message);
  }
  std::mt19937_64 rng(seed);
  return far[rng() % far.size()];
}

namespace {

// Every node seen whole in the frames, with the time of its first whole view and how often.
std::map<long long, PlantedMisread> wholeViews(const Renderer& renderer, const Walk& walk,
                                               const std::vector<double>& frame_starts, double exposure_s) {
  std::map<long long, PlantedMisread> seen;
  for (double start : frame_starts) {
    const double mid = start + 0.5 * exposure_s;
    const ExposurePath path = [&](double f) { return walk.cameraInMap(start + f * exposure_s); };
    for (const NodeInView& view : renderer.nodesInView(path)) {
      if (!view.whole) continue;
      auto inserted = seen.emplace(view.id, PlantedMisread());
      PlantedMisread& m = inserted.first->second;
      if (inserted.second) m.true_id = view.id, m.first_whole_s = mid;
      ++m.whole_frames;
    }
  }
  return seen;
}

std::vector<PlantedMisread> byFirstView(const std::map<long long, PlantedMisread>& seen) {
  std::vector<PlantedMisread> out;
  for (const auto& entry : seen) out.push_back(entry.second);
  std::sort(out.begin(), out.end(), [](const PlantedMisread& a, const PlantedMisread& b) {
    return a.first_whole_s != b.first_whole_s ? a.first_whole_s < b.first_whole_s : a.true_id < b.true_id;
  });
  return out;
}

}  // namespace

std::vector<PlantedMisread> choosePlantedOffset(const Renderer& renderer, const Walk& walk,
                                                const std::vector<double>& frame_starts, double exposure_s,
                                                const PlantOptions& options, double offset_x_m, double offset_y_m,
                                                double match_m) {
  std::vector<PlantedMisread> chosen;
  if (options.count <= 0) return chosen;
  const NodeMap& map = renderer.warehouse().trueMap();
  // The node at the offset of each candidate (-1: none within match_m).
  const auto atOffset = [&](const PlantedMisread& m) {
    const GroundNode* node = map.find(m.true_id);
    const double x = node->x + offset_x_m, y = node->y + offset_y_m;
    long long best = -1;
    double best_d = match_m;
    for (const GroundNode& n : map.nodes()) {
      const double d = std::hypot(n.x - x, n.y - y);
      if (n.id != m.true_id && d <= best_d) best = n.id, best_d = d;
    }
    return best;
  };
  std::vector<PlantedMisread> candidates;
  for (const PlantedMisread& m : byFirstView(wholeViews(renderer, walk, frame_starts, exposure_s)))
    if (m.first_whole_s >= options.skip_first_s && m.whole_frames >= std::max(1, options.min_whole_frames))
      candidates.push_back(m);
  const std::size_t k = static_cast<std::size_t>(options.count);
  // From a third of the way in, then later, then earlier: the first run of k consecutive candidates
  // whose offset nodes exist and are neither planted nor shown twice.
  std::vector<std::size_t> firsts;
  for (std::size_t i = candidates.size() / 3; i + k <= candidates.size(); ++i) firsts.push_back(i);
  for (std::size_t i = candidates.size() / 3; i-- > 0;)
    if (i + k <= candidates.size()) firsts.push_back(i);
  for (std::size_t first : firsts) {
    std::vector<PlantedMisread> run(candidates.begin() + first, candidates.begin() + first + k);
    std::vector<long long> used;
    for (const PlantedMisread& m : run) used.push_back(m.true_id);
    bool ok = true;
    for (PlantedMisread& m : run) {
      m.shown_id = atOffset(m);
      if (m.shown_id < 0 || std::find(used.begin(), used.end(), m.shown_id) != used.end()) {
        ok = false;
        break;
      }
      used.push_back(m.shown_id);
    }
    if (ok) return run;
  }
  char message[200];
  std::snprintf(message, sizeof(message),
                "cannot plant %d stickers at offset %.2f, %.2f m: no %d consecutive nodes seen whole after %.1f s "
                "have a node there (within %.2f m)",
                options.count, offset_x_m, offset_y_m, options.count, options.skip_first_s, match_m);
  throw std::runtime_error(message);
}

PlantedMisread choosePlantedStart(const Renderer& renderer, const Walk& walk, const std::vector<double>& frame_starts,
                                  double exposure_s, const PlantOptions& options, const std::vector<long long>& excluded,
                                  std::uint64_t seed) {
  const std::vector<PlantedMisread> seen = byFirstView(wholeViews(renderer, walk, frame_starts, exposure_s));
  if (seen.empty()) throw std::runtime_error("cannot plant the start: the walk shows no node whole");
  // The node the walk starts over; another node whole in the first frame could sort before it.
  PlantedMisread start = seen.front();
  for (const PlantedMisread& m : seen)
    if (m.true_id == walk.startNodeId()) start = m;
  std::vector<long long> not_shown = excluded;
  not_shown.push_back(start.true_id);
  start.shown_id = distantNodeId(renderer.warehouse().trueMap(), start.true_id, options.min_distance_m, not_shown,
                                 mixSeed(seed, 0x57a27));
  return start;
}

std::vector<PlantedMisread> choosePlantedMisreads(const Renderer& renderer, const Walk& walk,
                                                  const std::vector<double>& frame_starts, double exposure_s,
                                                  const PlantOptions& options, std::uint64_t seed) {
  std::vector<PlantedMisread> chosen;
  if (options.count <= 0) return chosen;
  const std::map<long long, PlantedMisread> seen = wholeViews(renderer, walk, frame_starts, exposure_s);
  std::vector<PlantedMisread> candidates;
  for (int min_frames = std::max(1, options.min_whole_frames); min_frames >= 1; --min_frames) {
    candidates.clear();
    for (const auto& entry : seen)
      if (entry.second.first_whole_s >= options.skip_first_s && entry.second.whole_frames >= min_frames)
        candidates.push_back(entry.second);
    if (static_cast<int>(candidates.size()) >= options.count) break;
  }
  if (static_cast<int>(candidates.size()) < options.count)
  {
    char message[200];
    std::snprintf(message, sizeof(message),
                  "cannot plant %d misreads: the camera sees only %zu nodes whole after the first %.1f s of the walk",
                  options.count, candidates.size(), options.skip_first_s);
    throw std::runtime_error(message);
  }
  std::sort(candidates.begin(), candidates.end(), [](const PlantedMisread& a, const PlantedMisread& b) {
    return a.first_whole_s != b.first_whole_s ? a.first_whole_s < b.first_whole_s : a.true_id < b.true_id;
  });
  // One from the middle half of each of `count` consecutive groups: spread over the walk, and
  // the last one not at its very end (the walk goes on after each misread).
  std::mt19937_64 rng(mixSeed(seed, 0x9a1e7ed));
  const std::size_t n = candidates.size(), k = static_cast<std::size_t>(options.count);
  for (std::size_t i = 0; i < k; ++i) {
    const std::size_t group_lo = i * n / k, group_hi = (i + 1) * n / k, quarter = (group_hi - group_lo) / 4;
    const std::size_t lo = group_lo + quarter, hi = std::max(lo + 1, group_hi - quarter);
    chosen.push_back(candidates[lo + rng() % (hi - lo)]);
  }
  std::vector<long long> excluded;  // no planted node is shown, no id is shown twice
  for (const PlantedMisread& m : chosen) excluded.push_back(m.true_id);
  for (std::size_t i = 0; i < chosen.size(); ++i) {
    chosen[i].shown_id = distantNodeId(renderer.warehouse().trueMap(), chosen[i].true_id, options.min_distance_m,
                                       excluded, mixSeed(seed, 0x5e0e1d, i));
    excluded.push_back(chosen[i].shown_id);
  }
  return chosen;
}

}  // namespace sim
}  // namespace ground_node_localization
