// simulate: renders a warehouse walk into a bag of interface.md's layout (plus _nodes.yaml and
// _truth.csv), or still PNGs with camera.yaml, nodes.yaml and truth.json. A thin layer over the
// ROS-free simulator library (src/sim/).
#include <malloc.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <future>
#include <iostream>
#include <map>
#include <memory>
#include <random>
#include <sstream>
#include <stdexcept>
#include <string>
#include <sys/stat.h>
#include <time.h>
#include <vector>

#include <geometry_msgs/PoseStamped.h>
#include <nav_msgs/Odometry.h>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <ros/time.h>
#include <rosbag/bag.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/CompressedImage.h>
#include <sensor_msgs/Image.h>
#include <tf2_msgs/TFMessage.h>

#include "ground_node_localization/sim/geometry.h"
#include "ground_node_localization/sim/statistics.h"
#include "ground_node_localization/sim/still.h"
#include "ground_node_localization/sim/walker.h"
#include "sim_bag_messages.h"
#include "simulate_fleet.h"
#include "tool_json.h"
#include "tool_options.h"

namespace sim = ground_node_localization::sim;
using ground_node_localization::NodeMap;
using ground_node_localization::NodeModel;

namespace {

constexpr double kDeg = M_PI / 180.0;

const char* kUsage =
    "usage: simulate --scenario NAME --seed N --duration S --out FILE.bag [options]\n"
    "       simulate --scenario NAME --seed N --stills DIR --count N [options]\n"
    "\n"
    "Renders a worker's walk through a simulated warehouse as the down camera on the lower back\n"
    "sees it. Bag mode writes FILE.bag (interface.md layout), FILE_nodes.yaml (the surveyed node\n"
    "map), FILE_truth.csv and FILE_cells.csv; stills mode writes DIR/still_NNNN.png, camera.yaml, nodes.yaml and\n"
    "truth.json. A statistics line ends every run.\n"
    "\n"
    "scenarios: slow fast backward crouch standing lowlight mixed\n";

const char* kEpilog = "\nExit status: 0 done, 1 a render or write failure, 2 bad arguments.\n";

struct Options {
  std::string scenario = "slow";
  std::uint64_t seed = 1;
  double duration_s = 30;
  std::string out;
  std::string stills_dir;
  int count = 20;
  double rate_hz = 15;
  int width = 1280, height = 1024;
  double focal_px = 2400;
  double lux = -1, exposure_ms = -1, gain = -1e9;
  sim::WarehouseOptions warehouse;
  sim::CalibrationError calibration;
  double mount_error_m = sim::kMountErrorM, mount_error_rad = sim::kMountErrorRad;
  sim::OdometryOptions odometry;
  bool decode_stats = true;
  sim::FloorStyle floor;
  bool quiet = false;
  std::string compressed;  // --compressed: "png", "jpeg" or empty (raw images)
  int jpeg_quality = 80;   // compressed_image_transport's default
  int plant_misreads = 0;
  bool plant_offset = false;  // --plant-offset given
  double plant_offset_x_m = 0, plant_offset_y_m = 0;
  bool plant_start = false;
  bool occluders = false;  // --occluders: shoes and pallets over the floor (bag mode)
  int workers = 0;  // --workers N >= 1: a fleet bag (simulate_fleet.h); 0: the plain layout
  int threads = 2;  // --threads: bag frames rendered at once (the bytes do not depend on it)
};

namespace po = ground_node_localization::tool_options::po;
using ground_node_localization::tool_options::formatNumber;
using ground_node_localization::tool_options::ranged;
using ground_node_localization::tool_options::rangedInteger;

[[noreturn]] void refuse(const std::string& reason) {
  ground_node_localization::tool_options::refuse("simulate", reason);
}

enum class Bound { kAny, kNonNegative, kPositive };

// A finite number bounded below only (ranged() wants both ends); lexical_cast alone takes "inf" and "nan".
po::typed_value<double>* number(double* target, const char* name, Bound bound) {
  return po::value<double>(target)->notifier([name, bound](double v) {
    const std::string flag = std::string("--") + name;
    if (!std::isfinite(v)) throw po::error(flag + " must be a finite number, not " + formatNumber(v));
    if (bound == Bound::kPositive && !(v > 0)) throw po::error(flag + " must be > 0, not " + formatNumber(v));
    if (bound == Bound::kNonNegative && v < 0) throw po::error(flag + " must be >= 0, not " + formatNumber(v));
  });
}

// The same with the current value as the default; shown as "0.002", not in lexical_cast's 17 digits.
po::typed_value<double>* numberOr(double* target, const char* name, Bound bound) {
  return number(target, name, bound)->default_value(*target, formatNumber(*target));
}

// The numbers inside --compressed jpeg:Q and --plant-offset DX,DY: finite, nothing after them, read by std::stod.
bool readNumber(const std::string& text, double* value) {
  std::size_t used = 0;
  try {
    *value = std::stod(text, &used);
  } catch (const std::exception&) {
    return false;
  }
  return used == text.size() && std::isfinite(*value);
}

Options parse(int argc, char** argv) {
  Options o;
  bool exact = false, no_decode_stats = false, no_rack_shadows = false, no_racks = false;
  long long seed = static_cast<long long>(o.seed), count = o.count, width = o.width, height = o.height;
  long long plant_misreads = o.plant_misreads, workers = 0, threads = o.threads;
  // Degrees on the command line, radians in the options: converted below when given.
  double survey_deg = o.warehouse.survey_yaw_sigma_rad / kDeg, mount_deg = o.mount_error_rad / kDeg;
  double vo_heading_deg = o.odometry.heading_random_walk / kDeg;
  std::string plant_offset;
  po::options_description options("options", 120);
  options.add_options()
      ("scenario", po::value(&o.scenario)->value_name("NAME")->default_value(o.scenario), "kind of walk and light")
      ("seed", rangedInteger(&seed, 0, 9000000000000000LL, "seed")->value_name("N")->default_value(seed),
       "everything random derives from it")
      ("duration", numberOr(&o.duration_s, "duration", Bound::kPositive)->value_name("S"),
       "seconds of walk (bag mode)")
      ("out", po::value(&o.out)->value_name("FILE.bag"), "bag mode: the bag to write (with FILE_nodes.yaml, "
       "FILE_truth.csv)")
      ("stills", po::value(&o.stills_dir)->value_name("DIR"), "stills mode: the directory to write")
      ("count", rangedInteger(&count, 1, 100000, "count")->value_name("N")->default_value(count),
       "stills to render (stills mode)")
      ("rate", ranged(&o.rate_hz, 5.0, 30.0, "rate")->value_name("HZ")->default_value(o.rate_hz),
       "camera frame rate, 5..30 (ground-node.md)")
      ("width", rangedInteger(&width, 64, 8192, "width")->value_name("PX")->default_value(width), "image width")
      ("height", rangedInteger(&height, 64, 8192, "height")->value_name("PX")->default_value(height), "image height")
      ("focal", numberOr(&o.focal_px, "focal", Bound::kPositive)->value_name("PX"), "true focal length")
      ("lux", number(&o.lux, "lux", Bound::kPositive)->value_name("L"), "override the scenario's light")
      ("exposure-ms", number(&o.exposure_ms, "exposure-ms", Bound::kPositive)->value_name("MS"),
       "override the scenario's exposure")
      ("gain", number(&o.gain, "gain", Bound::kAny)->value_name("G"), "override the scenario's gain (<= 0: auto)")
      ("warehouse-length", numberOr(&o.warehouse.length_m, "warehouse-length", Bound::kPositive)->value_name("M"),
       "warehouse length")
      ("warehouse-width", numberOr(&o.warehouse.width_m, "warehouse-width", Bound::kPositive)->value_name("M"),
       "warehouse width")
      ("node-spacing", numberOr(&o.warehouse.node_spacing_m, "node-spacing", Bound::kPositive)->value_name("M"),
       "distance between ground nodes")
      ("no-rack-shadows", po::bool_switch(&no_rack_shadows), "racks cast no shadows (and ceiling lights are even)")
      ("no-racks", po::bool_switch(&no_racks), "an open floor: no rack blocks, lane lines or shadows")
      ("survey-error-m",
       numberOr(&o.warehouse.survey_position_sigma_m, "survey-error-m", Bound::kNonNegative)->value_name("M"),
       "per-axis std of surveyed node positions")
      ("survey-error-deg", numberOr(&survey_deg, "survey-error-deg", Bound::kNonNegative)->value_name("D"),
       "std of surveyed node headings")
      ("calib-focal-error",
       numberOr(&o.calibration.focal_relative, "calib-focal-error", Bound::kNonNegative)->value_name("R"),
       "|fx_cal/fx - 1| of camera_info")
      ("calib-pp-error-px",
       numberOr(&o.calibration.principal_point_px, "calib-pp-error-px", Bound::kNonNegative)->value_name("P"),
       "principal point offset of camera_info")
      ("calib-distortion-error",
       numberOr(&o.calibration.distortion, "calib-distortion-error", Bound::kNonNegative)->value_name("K"),
       "|k1_cal - k1|, |k2_cal - k2|")
      ("mount-error-m", numberOr(&o.mount_error_m, "mount-error-m", Bound::kNonNegative)->value_name("M"),
       "/tf_static mount position vs the true one")
      ("mount-error-deg", numberOr(&mount_deg, "mount-error-deg", Bound::kNonNegative)->value_name("D"),
       "/tf_static mount rotation vs the true one")
      ("vo-scale-error", numberOr(&o.odometry.scale_error, "vo-scale-error", Bound::kNonNegative)->value_name("R"),
       "|VO distance / true distance - 1|")
      ("vo-heading-rw-deg", numberOr(&vo_heading_deg, "vo-heading-rw-deg", Bound::kNonNegative)->value_name("D"),
       "VO heading random walk, deg/sqrt(s)")
      ("exact", po::bool_switch(&exact), "every error amount above 0 (unit tests)")
      ("compressed", po::value(&o.compressed)->value_name("png|jpeg[:Q]"),
       "(bag mode) the images as sensor_msgs/CompressedImage on /camera/image_raw/compressed instead of raw (format "
       "as compressed_image_transport writes it; JPEG quality Q 1..100 [80]; PNG is lossless) [raw]")
      ("plant-misreads", rangedInteger(&plant_misreads, 0, 10000, "plant-misreads")->value_name("K")->default_value(0),
       "K real stickers print, in all 8 codes, the well-formed id of another node of the map at least 5 m away, "
       "while the node map lists them under their true id and place (wrong but valid reads). Bag mode: K nodes the "
       "camera sees whole, spread over the walk, none seen whole in its first 3 s; listed in FILE_planted.csv "
       "(true_id,shown_id). Stills mode: the nodes of K stills, spread over them; listed in DIR/planted.csv and as "
       "\"shown_id\" in their truth.json entries. _truth.csv and truth.json keep the true ids. Chosen from the seed")
      ("plant-offset", po::value(&plant_offset)->value_name("DX,DY"),
       "with --plant-misreads K (bag mode): the K planted stickers are K nodes seen whole one after another (from a "
       "third into the walk), each printing the id of the node found DX, DY metres (map x, y) from its true place, so "
       "that they agree with each other on one wrong relocation")
      ("plant-start", po::bool_switch(&o.plant_start),
       "(bag mode) the node the walk starts over (the first seen whole) prints the id of a node at least 5 m away; "
       "listed first in FILE_planted.csv")
      ("occluders", po::bool_switch(&o.occluders),
       "(bag mode) things over the floor hide parts of nodes: the wearer's shoes, stepping with the gait (they "
       "reach into the bottom of the view in a brisk walk), and planks and pallet corners lying static in the map, "
       "about a fifth of the aisle nodes partly under one (not the start node); from the seed, on random streams "
       "of their own (without the flag every render is unchanged). FILE_cells.csv, written either way, tells per "
       "frame and node which cells are in view and which of them visible")
      ("workers", rangedInteger(&workers, 1, 99, "workers")->value_name("N"),
       "(bag mode) N workers walk the warehouse at once, each in its namespace with prefixed frames (worker_01/...) "
       "and FILE_worker_01_truth.csv (simulate_fleet.h); without it one worker in the plain layout")
      ("threads", rangedInteger(&threads, 1, 64, "threads")->value_name("N")->default_value(threads),
       "(bag mode) frames rendered at once, each thread with a renderer of its own; a frame's pixels depend on its "
       "seed only, so the bag's bytes are the same for every N")
      ("no-decode-stats", po::bool_switch(&no_decode_stats), "skip the libdmtx pass of the statistics")
      ("quiet", po::bool_switch(&o.quiet), "no progress line");
  const po::variables_map values =
      ground_node_localization::tool_options::parseOrExit("simulate", argc, argv, options, kUsage, kEpilog).values;
  const auto given = [&values](const char* name) { return values.count(name) && !values[name].defaulted(); };
  o.seed = static_cast<std::uint64_t>(seed);
  o.count = static_cast<int>(count);
  o.width = static_cast<int>(width);
  o.height = static_cast<int>(height);
  o.plant_misreads = static_cast<int>(plant_misreads);
  o.workers = static_cast<int>(workers);
  o.threads = static_cast<int>(threads);
  o.decode_stats = !no_decode_stats;
  o.floor.shadows = !no_rack_shadows;
  o.warehouse.racks = !no_racks;
  // Only when given: the defaults stay the library's radians, unrounded by a trip through degrees.
  if (given("survey-error-deg")) o.warehouse.survey_yaw_sigma_rad = survey_deg * kDeg;
  if (given("mount-error-deg")) o.mount_error_rad = mount_deg * kDeg;
  if (given("vo-heading-rw-deg")) o.odometry.heading_random_walk = vo_heading_deg * kDeg;
  if (given("compressed")) {
    const std::string value = o.compressed;
    const std::size_t colon = value.find(':');
    o.compressed = value.substr(0, colon);
    if (o.compressed == "jpg") o.compressed = "jpeg";
    if (o.compressed != "png" && o.compressed != "jpeg")
      refuse("--compressed must be png or jpeg[:QUALITY], not '" + value + "'");
    if (colon != std::string::npos) {
      if (o.compressed != "jpeg") refuse("--compressed png takes no quality, not '" + value + "'");
      double q = 0;
      const std::string quality = value.substr(colon + 1);
      if (!readNumber(quality, &q)) refuse("bad value for --compressed: '" + quality + "'");
      if (q < 1 || q > 100 || q != std::floor(q))
        refuse("--compressed jpeg:QUALITY wants a whole number 1..100, not '" + value + "'");
      o.jpeg_quality = static_cast<int>(q);
    }
  }
  if (given("plant-offset")) {
    const std::size_t comma = plant_offset.find(',');
    if (comma == std::string::npos) refuse("--plant-offset wants DX,DY in metres, not '" + plant_offset + "'");
    o.plant_offset = true;
    const std::string dx = plant_offset.substr(0, comma), dy = plant_offset.substr(comma + 1);
    if (!readNumber(dx, &o.plant_offset_x_m)) refuse("bad value for --plant-offset: '" + dx + "'");
    if (!readNumber(dy, &o.plant_offset_y_m)) refuse("bad value for --plant-offset: '" + dy + "'");
    if (std::hypot(o.plant_offset_x_m, o.plant_offset_y_m) < 0.5)
      refuse("--plant-offset must move the stickers at least 0.5 m, not " + plant_offset);
  }
  if (exact) {
    o.warehouse.survey_position_sigma_m = o.warehouse.survey_yaw_sigma_rad = 0;
    o.calibration = {0, 0, 0};
    o.mount_error_m = o.mount_error_rad = 0;
    o.odometry.scale_error = o.odometry.heading_random_walk = o.odometry.tilt_error_sigma_rad = 0;
  }
  if (o.out.empty() == o.stills_dir.empty()) refuse("give exactly one of --out FILE.bag and --stills DIR");
  if (!o.out.empty() && (o.out.size() < 5 || o.out.substr(o.out.size() - 4) != ".bag"))
    refuse("--out must name a .bag file, not '" + o.out + "'");
  if (!o.compressed.empty() && !o.stills_dir.empty())
    refuse("--compressed is for bag mode (--out); stills are PNG files");
  if (!o.compressed.empty() && o.workers > 0)
    refuse("--compressed is for the single-worker bag; the fleet bag (--workers) writes raw images");
  if (o.plant_offset && o.plant_misreads <= 0)
    refuse("--plant-offset needs --plant-misreads K (how many stickers agree on the offset)");
  if ((o.plant_offset || o.plant_start) && !o.stills_dir.empty())
    refuse("--plant-offset and --plant-start are for bag mode (--out)");
  if (o.occluders && (!o.stills_dir.empty() || o.workers > 0))
    refuse("--occluders is for the single-worker bag (--out without --workers)");
  if (o.workers > 0 && (!o.stills_dir.empty() || o.plant_misreads > 0 || o.plant_start))
    refuse("--workers is for bag mode (--out) without planted stickers");
  try {
    sim::scenarioByName(o.scenario);  // throws std::invalid_argument naming the known ones
  } catch (const std::invalid_argument& e) {
    refuse(e.what());
  }
  return o;
}

// stampAt, poseMsg, transformMsg, cameraInfoMsg: shared with the fleet writer.
using namespace ground_node_localization::sim_bag;

std::string baseName(const std::string& bag_path) { return bag_path.substr(0, bag_path.size() - 4); }

// truth.json through nlohmann-json: keys in the order written, NaN as null.
using Json = ground_node_localization::OrderedJson;

Json jsonPose(const sim::Pose& p) {
  const auto q = p.quaternion();
  return {{"x", p.t[0]}, {"y", p.t[1]}, {"z", p.t[2]}, {"qx", q[0]}, {"qy", q[1]}, {"qz", q[2]}, {"qw", q[3]}};
}

void writeCameraYaml(const std::string& path, const sim::CameraIntrinsics& k) {
  std::ofstream out(path);
  if (!out) throw std::runtime_error("cannot write " + path);
  out.precision(10);
  out << "image_width: " << k.width << "\nimage_height: " << k.height << "\ncamera_name: down_camera\n"
      << "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [" << k.fx << ", 0, " << k.cx << ", 0, " << k.fy << ", " << k.cy
      << ", 0, 0, 1]\n"
      << "distortion_model: plumb_bob\n"
      << "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [" << k.distortion[0] << ", " << k.distortion[1]
      << ", " << k.distortion[2] << ", " << k.distortion[3] << ", " << k.distortion[4] << "]\n"
      << "rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n"
      << "projection_matrix:\n  rows: 3\n  cols: 4\n  data: [" << k.fx << ", 0, " << k.cx << ", 0, 0, " << k.fy << ", "
      << k.cy << ", 0, 0, 0, 1, 0]\n";
  if (!out) throw std::runtime_error("cannot write " + path);
}

// Progress on stderr at most once a second (a single rewritten line).
class Progress {
 public:
  Progress(bool quiet, int total)
      : quiet_(quiet), total_(total), start_(std::chrono::steady_clock::now()), last_(start_) {}
  void update(int done) {
    if (quiet_) return;
    const auto now = std::chrono::steady_clock::now();
    if (std::chrono::duration<double>(now - last_).count() < 1.0 && done < total_) return;
    last_ = now;
    const double elapsed = std::chrono::duration<double>(now - start_).count();
    std::fprintf(stderr, "\rsimulate: frame %d/%d, %.1f frames/s   ", done, total_, elapsed > 0 ? done / elapsed : 0.0);
    if (done >= total_) std::fprintf(stderr, "\n");
  }

 private:
  bool quiet_;
  int total_;
  std::chrono::steady_clock::time_point start_, last_;
};

void writePlantedCsv(const std::string& path, const std::map<long long, long long>& shown_by_true,
                     const std::vector<long long>& order) {
  std::ofstream out(path);
  if (!out) throw std::runtime_error("cannot write " + path);
  out << "true_id,shown_id\n";
  for (long long id : order) out << id << "," << shown_by_true.at(id) << "\n";
  if (!out) throw std::runtime_error("cannot write " + path);
}

struct RunContext {
  Options options;
  sim::Scenario scenario;
  std::shared_ptr<sim::Warehouse> warehouse;
  sim::CameraIntrinsics optics, calibrated;
  std::unique_ptr<sim::Renderer> renderer;
  sim::RunStatistics statistics;
  double render_seconds = 0;      // wall clock
  double render_cpu_seconds = 0;  // CPU time of the rendering threads, summed
  std::vector<std::pair<std::string, double>> stage_ms_sum;
  long long sub_exposures = 0;
  int rendered = 0;
};

std::vector<sim::NodeInView> wholeNodes(const std::vector<sim::NodeInView>& nodes) {
  std::vector<sim::NodeInView> out;
  for (const sim::NodeInView& n : nodes)
    if (n.whole) out.push_back(n);
  return out;
}

// One rendered frame with what it cost: wall and CPU time of the thread that rendered it.
struct TimedFrame {
  sim::RenderedFrame frame;
  double wall_s = 0.0, cpu_s = 0.0;
};

double threadCpuSeconds() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return static_cast<double>(t.tv_sec) + 1e-9 * static_cast<double>(t.tv_nsec);
}

TimedFrame renderTimed(const sim::Renderer& renderer, const sim::ImagingConditions& conditions,
                       const sim::ExposurePath& path, std::uint64_t frame_seed,
                       const std::vector<sim::FloorOccluder>& occluders) {
  TimedFrame out;
  const auto a = std::chrono::steady_clock::now();
  const double cpu = threadCpuSeconds();
  out.frame = renderer.render(path, conditions, frame_seed, occluders);
  out.cpu_s = threadCpuSeconds() - cpu;
  out.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - a).count();
  return out;
}

// Adds a frame's cost to the run's figures; `wall_s`: the wall time it added to the run.
void account(RunContext& run, const TimedFrame& timed, double wall_s) {
  const sim::RenderedFrame& frame = timed.frame;
  run.render_cpu_seconds += timed.cpu_s;
  run.render_seconds += wall_s;
  ++run.rendered;
  run.sub_exposures += frame.sub_exposures;
  if (run.stage_ms_sum.empty())
    for (const auto& stage : frame.stage_ms) run.stage_ms_sum.emplace_back(stage.first, 0.0);
  for (std::size_t i = 0; i < frame.stage_ms.size() && i < run.stage_ms_sum.size(); ++i)
    run.stage_ms_sum[i].second += frame.stage_ms[i].second;
}

sim::RenderedFrame renderCounted(RunContext& run, const sim::ExposurePath& path, std::uint64_t frame_seed,
                                 const std::vector<sim::FloorOccluder>& occluders = {}) {
  TimedFrame timed = renderTimed(*run.renderer, run.scenario.conditions, path, frame_seed, occluders);
  account(run, timed, timed.wall_s);
  return std::move(timed.frame);
}

void addStatistics(RunContext& run, const sim::RenderedFrame& frame, const std::vector<sim::NodeInView>& whole) {
  bool decoded = false, misread = false;
  if (run.options.decode_stats) {
    for (std::size_t i = 0; i < whole.size() && i < 2 && !decoded; ++i) {
      const sim::DecodeOutcome outcome = sim::decodeNodeRegion(frame.image, whole[i], run.warehouse->model(), 80);
      decoded |= outcome.decoded;
      misread |= outcome.misread;
    }
  }
  run.statistics.addFrame(whole, decoded, misread);
}

void runBag(RunContext& run) {
  const Options& o = run.options;
  sim::WalkOptions walk_options;
  walk_options.duration_s = o.duration_s;
  const sim::Walk walk(*run.warehouse, run.scenario, walk_options, o.seed);
  const sim::Pose mount_true = walk_options.mount;
  const sim::Pose mount_published = sim::perturbPose(mount_true, o.mount_error_m, o.mount_error_rad, o.seed);
  const std::vector<sim::OdometrySample> odometry = sim::simulateOdometry(walk, o.odometry, o.seed);
  const double exposure_s = run.scenario.conditions.exposure_ms * 1e-3;
  const int frames = static_cast<int>(std::floor((o.duration_s - exposure_s) * o.rate_hz)) + 1;

  const std::string base = baseName(o.out);
  if (o.plant_misreads > 0 || o.plant_start) {
    // Chosen from the truth of the frames to come (no pixels), planted before the first render.
    std::vector<double> starts;
    for (int k = 0; k < frames; ++k) starts.push_back(k / o.rate_hz);
    sim::PlantOptions plant;
    plant.count = o.plant_misreads;
    const std::vector<sim::PlantedMisread> planted =
        o.plant_offset ? sim::choosePlantedOffset(*run.renderer, walk, starts, exposure_s, plant, o.plant_offset_x_m,
                                                  o.plant_offset_y_m)
                       : sim::choosePlantedMisreads(*run.renderer, walk, starts, exposure_s, plant, o.seed);
    std::vector<long long> order;
    if (o.plant_start) {
      std::vector<long long> taken;  // the start shows no id that a planted sticker has or shows
      for (const sim::PlantedMisread& m : planted) taken.push_back(m.true_id), taken.push_back(m.shown_id);
      const sim::PlantedMisread start =
          sim::choosePlantedStart(*run.renderer, walk, starts, exposure_s, plant, taken, o.seed);
      run.warehouse->plantMisread(start.true_id, start.shown_id);
      order.push_back(start.true_id);
      std::printf("planted start: node %lld shows id %lld (first whole at %.2f s, whole in %d frames)\n", start.true_id,
                  start.shown_id, start.first_whole_s, start.whole_frames);
    }
    for (const sim::PlantedMisread& m : planted) {
      run.warehouse->plantMisread(m.true_id, m.shown_id);
      order.push_back(m.true_id);
      std::printf("planted misread: node %lld shows id %lld (first whole at %.2f s, whole in %d frames)\n", m.true_id,
                  m.shown_id, m.first_whole_s, m.whole_frames);
    }
    writePlantedCsv(base + "_planted.csv", run.warehouse->plantedMisreads(), order);
  }
  run.warehouse->surveyedMap().saveFile(base + "_nodes.yaml");
  std::ofstream csv(base + "_truth.csv");
  if (!csv) throw std::runtime_error("cannot write " + base + "_truth.csv");
  csv << "stamp_ns,node_id,rotation,code_px,blur_px\n";
  // Partial-node truth: the cells of every node with a cell centre in the image, and which of them
  // the occluders leave visible (all of those in view without --occluders).
  std::ofstream cells_csv(base + "_cells.csv");
  if (!cells_csv) throw std::runtime_error("cannot write " + base + "_cells.csv");
  cells_csv << "stamp_ns,node_id,cells_in_view,cells_visible,visible_mask\n";
  const std::vector<sim::FloorOccluder> pallets =
      o.occluders ? sim::palletOccluders(*run.warehouse, walk.startNodeId()) : std::vector<sim::FloorOccluder>();

  rosbag::Bag bag;
  bag.open(o.out, rosbag::bagmode::Write);
  const ros::Time t0 = stampAt(0.0);
  {
    // /tf_static, latched as tf2_ros' static broadcaster publishes it.
    tf2_msgs::TFMessage message;
    message.transforms.push_back(transformMsg(mount_published, t0, "vest", "down_camera_optical"));
    auto header = boost::make_shared<ros::M_string>();
    (*header)["callerid"] = "/simulate";
    (*header)["latching"] = "1";
    (*header)["type"] = ros::message_traits::datatype(message);
    (*header)["md5sum"] = ros::message_traits::md5sum(message);
    (*header)["message_definition"] = ros::message_traits::definition(message);
    bag.write("/tf_static", t0, message, header);
  }
  const auto writeTruth = [&](double t) {
    geometry_msgs::PoseStamped truth;
    truth.header.stamp = stampAt(t);
    truth.header.frame_id = "map";
    truth.pose = poseMsg(walk.vestInMap(t));
    bag.write("/ground_truth/pose", truth.header.stamp, truth);
  };
  const auto writeOdometry = [&](const sim::OdometrySample& s) {
    const ros::Time stamp = stampAt(s.t_s);
    tf2_msgs::TFMessage tf;
    tf.transforms.push_back(transformMsg(s.odom_to_vest, stamp, "odom", "vest"));
    bag.write("/tf", stamp, tf);
    nav_msgs::Odometry vo;
    vo.header.stamp = stamp;
    vo.header.frame_id = "odom";
    vo.child_frame_id = "vest";
    vo.pose.pose = poseMsg(s.odom_to_vest);
    vo.twist.twist.linear.x = s.linear_velocity[0], vo.twist.twist.linear.y = s.linear_velocity[1];
    vo.twist.twist.linear.z = s.linear_velocity[2];
    vo.twist.twist.angular.x = s.angular_velocity[0], vo.twist.twist.angular.y = s.angular_velocity[1];
    vo.twist.twist.angular.z = s.angular_velocity[2];
    // Drift grows with time: a covariance that says so (metres^2, radians^2).
    const double position_var = std::pow(0.01 + o.odometry.scale_error * 0.5 * s.t_s, 2);
    const double yaw_var = std::pow(o.odometry.heading_random_walk, 2) * std::max(s.t_s, 1.0);
    vo.pose.covariance[0] = vo.pose.covariance[7] = position_var;
    vo.pose.covariance[14] = 1e-4;
    vo.pose.covariance[21] = vo.pose.covariance[28] = 1e-5;
    vo.pose.covariance[35] = yaw_var;
    for (int d = 0; d < 6; ++d) vo.twist.covariance[7 * d] = d < 3 ? 0.01 : 0.001;
    bag.write("/vo/odom", stamp, vo);
    writeTruth(s.t_s);
  };
  std::size_t next_odometry = 0;
  Progress progress(o.quiet, frames);
  const sensor_msgs::CameraInfo info_template = cameraInfoMsg(run.calibrated);
  // What frame k is rendered from: its exposure path, the occluders over the floor then, its seed.
  struct FrameJob {
    double mid = 0.0;
    sim::ExposurePath path;
    std::vector<sim::FloorOccluder> occluders;
    std::uint64_t seed = 0;
  };
  const auto frameJob = [&](int k) {
    FrameJob job;
    const double start = k / o.rate_hz;
    job.mid = start + 0.5 * exposure_s;
    job.path = [&walk, start, exposure_s](double f) { return walk.cameraInMap(start + f * exposure_s); };
    job.occluders = pallets;
    if (o.occluders) {
      const std::vector<sim::FloorOccluder> feet = walk.feetAt(job.mid);
      job.occluders.insert(job.occluders.end(), feet.begin(), feet.end());
    }
    job.seed = sim::mixSeed(o.seed, 0xf7a3, k);
    return job;
  };
  // --threads: frames k .. k + N - 1 render at once, each thread on a renderer of its own (a Renderer is
  // not thread-safe: its sticker cache); they are written in order on this thread.
  std::vector<std::unique_ptr<sim::Renderer>> renderers;
  for (int t = 1; t < o.threads; ++t)
    renderers.push_back(std::make_unique<sim::Renderer>(run.warehouse, run.optics, o.floor));
  std::vector<FrameJob> jobs;
  std::vector<TimedFrame> batch;
  for (int k = 0; k < frames; ++k) {
    const int slot = k % o.threads;
    if (slot == 0) {
      const int count = std::min(o.threads, frames - k);
      jobs.clear();
      for (int i = 0; i < count; ++i) jobs.push_back(frameJob(k + i));
      const auto batch_start = std::chrono::steady_clock::now();
      std::vector<std::future<TimedFrame>> others;
      for (int i = 1; i < count; ++i)
        others.push_back(std::async(std::launch::async, [&, i] {
          return renderTimed(*renderers[i - 1], run.scenario.conditions, jobs[i].path, jobs[i].seed, jobs[i].occluders);
        }));
      batch.clear();
      batch.push_back(renderTimed(*run.renderer, run.scenario.conditions, jobs[0].path, jobs[0].seed, jobs[0].occluders));
      for (auto& other : others) batch.push_back(other.get());
      const double batch_wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - batch_start).count();
      for (const TimedFrame& timed : batch) account(run, timed, batch_wall_s / count);
    }
    const FrameJob& job = jobs[static_cast<std::size_t>(slot)];
    const double mid = job.mid;
    const sim::ExposurePath& path = job.path;
    const std::vector<sim::FloorOccluder>& occluders = job.occluders;
    // Odometry (and truth at its stamps) up to this image, in time order.
    while (next_odometry < odometry.size() && odometry[next_odometry].t_s <= mid)
      writeOdometry(odometry[next_odometry++]);
    const sim::RenderedFrame& frame = batch[static_cast<std::size_t>(slot)].frame;
    const ros::Time stamp = stampAt(mid);
    sensor_msgs::Image image;
    image.header.stamp = stamp;
    image.header.frame_id = "down_camera_optical";
    image.height = frame.image.rows;
    image.width = frame.image.cols;
    image.encoding = "mono8";
    image.is_bigendian = 0;
    image.step = frame.image.cols;
    image.data.assign(frame.image.data, frame.image.data + frame.image.total());
    if (o.compressed.empty()) {
      bag.write("/camera/image_raw", stamp, image);
    } else {
      // As compressed_image_transport publishes it: <image topic>/compressed, format "<encoding>; <codec>
      // compressed <encoding>".
      sensor_msgs::CompressedImage compressed;
      compressed.header = image.header;
      compressed.format = "mono8; " + o.compressed + " compressed mono8";
      const std::vector<int> params = o.compressed == "jpeg"
                                          ? std::vector<int>{cv::IMWRITE_JPEG_QUALITY, o.jpeg_quality}
                                          : std::vector<int>{cv::IMWRITE_PNG_COMPRESSION, 3};
      if (!cv::imencode(o.compressed == "jpeg" ? ".jpg" : ".png", frame.image, compressed.data, params))
        throw std::runtime_error("cannot encode frame " + std::to_string(k) + " as " + o.compressed);
      bag.write("/camera/image_raw/compressed", stamp, compressed);
    }
    sensor_msgs::CameraInfo info = info_template;
    info.header = image.header;
    bag.write("/camera/camera_info", stamp, info);
    writeTruth(mid);
    const std::vector<sim::NodeInView> whole = wholeNodes(frame.nodes);
    const long long stamp_ns = static_cast<long long>(stamp.sec) * 1000000000LL + stamp.nsec;
    for (const sim::NodeInView& n : whole) {
      char row[160];
      std::snprintf(row, sizeof(row), "%lld,%lld,%d,%.3f,%.3f\n", stamp_ns, n.id, n.rotation, n.code_px, n.blur_px);
      csv << row;
    }
    for (const sim::NodeCells& n : run.renderer->cellsInView(path, occluders)) {
      char row[160];
      std::snprintf(row, sizeof(row), "%lld,%lld,%d,%d,%d\n", stamp_ns, n.id, __builtin_popcount(n.in_view_mask),
                    __builtin_popcount(n.visible_mask), n.visible_mask);
      cells_csv << row;
    }
    addStatistics(run, frame, whole);
    progress.update(k + 1);
  }
  while (next_odometry < odometry.size()) writeOdometry(odometry[next_odometry++]);  // after the last image
  bag.close();
  if (!csv) throw std::runtime_error("cannot write " + base + "_truth.csv");
  if (!cells_csv) throw std::runtime_error("cannot write " + base + "_cells.csv");
}

// --workers N: the fleet's bag (simulate_fleet.cpp), rendered and counted by this run.
void runFleetBag(RunContext& run) {
  const Options& o = run.options;
  ground_node_localization::FleetBagRequest request;
  request.out_path = o.out;
  request.seed = o.seed;
  request.duration_s = o.duration_s;
  request.rate_hz = o.rate_hz;
  request.scenario = run.scenario;
  request.warehouse = run.warehouse.get();
  request.optics = run.optics;
  request.calibration = o.calibration;
  request.mount_error_m = o.mount_error_m;
  request.mount_error_rad = o.mount_error_rad;
  request.odometry = o.odometry;
  request.fleet.workers = o.workers;
  request.quiet = o.quiet;
  request.render = [&run](const sim::ExposurePath& path, std::uint64_t frame_seed) {
    return renderCounted(run, path, frame_seed);
  };
  request.frame_done = [&run](const sim::RenderedFrame& frame, const std::vector<sim::NodeInView>& whole) {
    addStatistics(run, frame, whole);
  };
  ground_node_localization::writeFleetBag(request);
}

void runStills(RunContext& run) {
  const Options& o = run.options;
  if (mkdir(o.stills_dir.c_str(), 0755) != 0 && errno != EEXIST)
    throw std::runtime_error("cannot create " + o.stills_dir);
  writeCameraYaml(o.stills_dir + "/camera.yaml", run.calibrated);
  run.warehouse->surveyedMap().saveFile(o.stills_dir + "/nodes.yaml");
  std::mt19937_64 rng(sim::mixSeed(o.seed, 0x571115));
  std::uniform_real_distribution<double> u(0.0, 1.0);
  // Mostly nodes on the aisles (where people walk), some under the racks.
  const std::vector<ground_node_localization::GroundNode> all_nodes = run.warehouse->trueMap().nodes();
  const std::vector<ground_node_localization::GroundNode> aisle_nodes = run.warehouse->aisleNodes();
  const double exposure_s = run.scenario.conditions.exposure_ms * 1e-3;
  std::ofstream json(o.stills_dir + "/truth.json");
  if (!json) throw std::runtime_error("cannot write " + o.stills_dir + "/truth.json");
  // First every view (the random draws in the order they always had), then the planted
  // misreads among the nodes of those views, then the pixels.
  struct View {
    sim::ExposurePath path;
    sim::Pose camera;
    const ground_node_localization::GroundNode* target = nullptr;
  };
  std::vector<View> views;
  for (int i = 0; i < o.count; ++i) {
    // One in five views shows no node; the others a whole node from the device's envelope:
    // camera 0.55..1.1 m high, 25..60 deg below horizontal, the node anywhere in the image.
    const bool want_node = i % 5 != 4;
    sim::Pose camera;
    std::vector<sim::NodeInView> in_view;
    const ground_node_localization::GroundNode* target = nullptr;
    for (int attempt = 0; attempt < 200; ++attempt) {
      const auto& nodes = (u(rng) < 0.8 && !aisle_nodes.empty()) ? aisle_nodes : all_nodes;
      const auto& n = nodes[rng() % nodes.size()];
      const double height = 0.55 + 0.55 * u(rng), tilt = (25 + 35 * u(rng)) * kDeg;
      const double azimuth = 2 * M_PI * u(rng);
      const double reach = height / std::tan(tilt);
      const double spread = want_node ? 0.3 : 0.8;  // metres of floor around the node to aim at
      const cv::Vec3d look(n.x + spread * (2 * u(rng) - 1), n.y + spread * (2 * u(rng) - 1), 0);
      const cv::Vec3d eye = look - reach * cv::Vec3d(std::cos(azimuth), std::sin(azimuth), 0) + cv::Vec3d(0, 0, height);
      camera = sim::cameraLookingAt(eye, look, (2 * u(rng) - 1) * 6 * kDeg);
      in_view = run.renderer->nodesInView([&](double) { return camera; });
      const std::vector<sim::NodeInView> whole = wholeNodes(in_view);
      if (want_node && !whole.empty()) {
        target = run.warehouse->trueMap().find(whole.front().id);
        break;
      }
      if (!want_node && in_view.empty()) break;
    }
    // Motion during the exposure as when walking at the scenario's pace.
    const bool quick = run.scenario.name == "fast" || run.scenario.name == "mixed";
    const double speed = run.scenario.name == "standing" ? 0.05 : quick ? 1.8 : 0.9;  // m/s, at most
    const double direction = 2 * M_PI * u(rng);
    const cv::Vec3d velocity = speed * u(rng) * cv::Vec3d(std::cos(direction), std::sin(direction), 0);
    const cv::Vec3d spin((2 * u(rng) - 1) * 0.4, (2 * u(rng) - 1) * 0.4, (2 * u(rng) - 1) * 0.3);
    views.push_back({sim::constantVelocityPath(camera, velocity, spin, exposure_s), camera, target});
  }
  if (o.plant_misreads > 0) {
    std::vector<long long> targets;  // distinct nodes of the views, in view order
    for (const View& v : views)
      if (v.target && std::find(targets.begin(), targets.end(), v.target->id) == targets.end())
        targets.push_back(v.target->id);
    const std::size_t n = targets.size(), k = static_cast<std::size_t>(o.plant_misreads);
    if (n < k)
      throw std::runtime_error("cannot plant " + std::to_string(k) + " misreads: the stills show only " +
                               std::to_string(n) + " distinct nodes");
    std::mt19937_64 pick(sim::mixSeed(o.seed, 0x9a1e7ed));
    std::vector<long long> order, excluded;
    for (std::size_t g = 0; g < k; ++g) order.push_back(targets[g * n / k + pick() % ((g + 1) * n / k - g * n / k)]);
    excluded = order;
    for (std::size_t g = 0; g < k; ++g) {
      const long long shown = sim::distantNodeId(run.warehouse->trueMap(), order[g], 5.0, excluded,
                                                 sim::mixSeed(o.seed, 0x5e0e1d, g));
      run.warehouse->plantMisread(order[g], shown);
      excluded.push_back(shown);
      std::printf("planted misread: node %lld shows id %lld\n", order[g], shown);
    }
    writePlantedCsv(o.stills_dir + "/planted.csv", run.warehouse->plantedMisreads(), order);
  }
  Json entries = Json::array();
  Progress progress(o.quiet, o.count);
  for (int i = 0; i < o.count; ++i) {
    const sim::Pose& camera = views[i].camera;
    const ground_node_localization::GroundNode* target = views[i].target;
    const sim::RenderedFrame frame = renderCounted(run, views[i].path, sim::mixSeed(o.seed, 0x5e1f, i));
    char name[64];
    std::snprintf(name, sizeof(name), "still_%04d.png", i);
    if (!cv::imwrite(o.stills_dir + "/" + name, frame.image))
      throw std::runtime_error(std::string("cannot write ") + name);
    const std::vector<sim::NodeInView> whole = wholeNodes(frame.nodes);
    const sim::NodeInView* view = nullptr;
    for (const sim::NodeInView& n : whole)
      if (target && n.id == target->id) view = &n;
    if (!view && !whole.empty()) view = &whole.front();
    Json entry = {{"image", name}, {"camera_in_map", jsonPose(camera)}};
    if (view) {
      entry["node_id"] = view->id;
      if (view->shown_id != view->id) entry["shown_id"] = view->shown_id;  // a planted misread
      entry["camera_in_node"] = jsonPose(view->camera_in_node);
      entry["rotation"] = view->rotation;
      entry["code_px"] = view->code_px;
      entry["blur_px"] = view->blur_px;
      entry["points"] = Json::array();
      for (int c = 0; c < 9; ++c) entry["points"].push_back({view->cell_centres[c][0], view->cell_centres[c][1]});
    } else {
      for (const char* key : {"node_id", "camera_in_node", "rotation", "code_px", "blur_px", "points"}) entry[key] = nullptr;
    }
    entry["nodes_partly_in_view"] = frame.nodes.size();
    entries.push_back(entry);
    addStatistics(run, frame, whole);
    progress.update(i + 1);
  }
  json << entries.dump(2) << "\n";
  if (!json) throw std::runtime_error("cannot write truth.json");
}

}  // namespace

int main(int argc, char** argv) {
  // Frames allocate the same large buffers again and again: keep them in the heap (no page faults).
  mallopt(M_MMAP_THRESHOLD, 256 << 20);
  mallopt(M_TRIM_THRESHOLD, 1 << 30);
  cv::setNumThreads(1);  // the speed figure is per core; bytes do not depend on it
  RunContext run;
  run.options = parse(argc, argv);  // a bad argument ends here: one line, exit 2
  try {
    const Options& o = run.options;
    run.scenario = sim::scenarioByName(o.scenario);
    if (o.lux > 0) run.scenario.conditions.illuminance_lux = o.lux;
    if (o.exposure_ms > 0) run.scenario.conditions.exposure_ms = o.exposure_ms;
    if (o.gain > -1e8) run.scenario.conditions.gain = o.gain;
    run.warehouse = std::make_shared<sim::Warehouse>(o.warehouse, NodeModel(), o.seed);
    run.optics = sim::CameraIntrinsics::referenceDevice(o.width, o.height, o.focal_px);
    run.calibrated = sim::perturbCalibration(run.optics, o.calibration, o.seed);
    run.renderer = std::make_unique<sim::Renderer>(run.warehouse, run.optics, o.floor);
    if (!o.out.empty() && o.workers > 0) runFleetBag(run);
    else if (!o.out.empty()) runBag(run);
    else runStills(run);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "simulate: %s\n", e.what());
    return 1;
  }
  std::printf("%s\n", run.statistics.line(run.scenario.name).c_str());
  std::printf("rendering: %d frames of %dx%d (motion blur, anti-aliasing, noise) in %.1f s CPU on one thread = %.1f "
              "frames/s (wall clock %.1f frames/s)\n",
              run.rendered, run.optics.width, run.optics.height, run.render_cpu_seconds,
              run.render_cpu_seconds > 0 ? run.rendered / run.render_cpu_seconds : 0.0,
              run.render_seconds > 0 ? run.rendered / run.render_seconds : 0.0);
  if (run.rendered > 0) {
    std::printf("mean per frame: %.1f sub-exposures;", static_cast<double>(run.sub_exposures) / run.rendered);
    for (const auto& stage : run.stage_ms_sum)
      std::printf(" %s %.1f ms", stage.first.c_str(), stage.second / run.rendered);
    std::printf(" (wall clock)\n");
  }
  return 0;
}
