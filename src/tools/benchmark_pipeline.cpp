// benchmark_pipeline: times the core pipeline on one core over a simulated 1280 x 1024 walk,
// frames with and without a node, our variant and the paper's literal variant (whole-frame
// undistortion, ORB on the full frame) on the same frames in the same run, and scores accuracy
// on sharp frames with a whole node in view (sharp by the simulator's truth: the node centre
// travels less than half a module during the exposure).
//
//   benchmark_pipeline [--frames N] [--seed S] [--no-literal]
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <memory>
#include <string>
#include <random>
#include <vector>

#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>

#include "ground_node_localization/pipeline.h"
#include "ground_node_localization/sim/still.h"
#include "ground_node_localization/sim/renderer.h"
#include "ground_node_localization/sim/walker.h"
#include "ground_node_localization/sim/warehouse.h"
#include "tool_options.h"
#include "tracking_benchmark.h"
#include "tool_stats.h"

using namespace ground_node_localization;
namespace sim = ground_node_localization::sim;

namespace {

using ground_node_localization::tool_stats::percentile;

struct Timing {
  std::map<std::string, std::vector<double>> per_stage;
  std::vector<double> total;
  void add(const PipelineResult& r) {
    for (const auto& t : r.times)
      if (t.name != "total") per_stage[t.name].push_back(t.ms);
    for (const auto& t : r.detection.times) per_stage["detect." + t.name].push_back(t.ms);
    total.push_back(r.total_ms);
  }
  void print(const char* label) const {
    std::printf("  %-30s frames %4zu  total median %6.2f ms  p99 %6.2f ms\n", label, total.size(),
                percentile(total, 0.5), percentile(total, 0.99));
    for (const auto& [name, v] : per_stage)
      std::printf("      %-24s median %6.2f ms  p99 %6.2f ms  (%zu)\n", name.c_str(), percentile(v, 0.5),
                  percentile(v, 0.99), v.size());
  }
};

// The blur gate's alpha: stills at 1.0 - 1.5 m, random azimuth, motion blur from 0 to 2 modules;
// "sharp" by truth = the node centre travels at most half a module. Prints the focus ratio
// (focus measure / mean intensity) per blur bin and the alpha with the best balanced accuracy.
int calibrateBlur(const NodeModel& model, int count, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> uniform(0.0, 1.0);
  NodeDetectorParams params;
  std::vector<std::pair<double, double>> samples;  // (blur in modules, focus ratio)
  for (int i = 0; i < count; ++i) {
    sim::StillRequest request;
    request.model = model;
    const double distance = 1.0 + 0.5 * uniform(rng);
    request.camera_in_node = sim::cameraViewingNode(distance, (45 + 10 * uniform(rng)) * M_PI / 180,
                                                    2 * M_PI * uniform(rng), 0.1 * (uniform(rng) - 0.5));
    const double module_px = 2400.0 * model.moduleSize() / distance;
    const double blur_modules = 2.0 * uniform(rng);
    const double exposure_s = request.conditions.exposure_ms / 1000.0;
    const double speed = blur_modules * module_px / 2400.0 * distance / exposure_s;  // m/s across the view
    const double direction = 2 * M_PI * uniform(rng);
    request.linear_velocity = {speed * std::cos(direction), speed * std::sin(direction), 0};
    request.seed = seed * 7919 + i;
    const sim::Still still = sim::renderStill(request);
    const NodeMap map("map", 0.0, model, {request.node_in_map});
    NodeDetector detector(model, params);
    const NodeDetectorResult r = detector.detect(still.image, CameraModel(sim::toCalibration(still.calibrated)));
    if (!r.found || !still.truth.whole) continue;
    const double truth_modules = still.truth.blur_px / (still.truth.code_px / model.code_modules);
    samples.push_back({truth_modules, r.roi.focus_measure / std::max(1.0f, r.roi.mean_intensity)});
  }
  std::printf("blur calibration: %zu stills with a detected, whole node\n", samples.size());
  for (double lo = 0; lo < 2.0; lo += 0.25) {
    std::vector<double> ratios;
    for (const auto& [b, q] : samples)
      if (b >= lo && b < lo + 0.25) ratios.push_back(q);
    std::printf("  blur %.2f-%.2f modules: %3zu stills, focus ratio p10 %.3f median %.3f p90 %.3f\n", lo, lo + 0.25,
                ratios.size(), percentile(ratios, 0.1), percentile(ratios, 0.5), percentile(ratios, 0.9));
  }
  double best_alpha = 0, best_score = 0;
  for (double alpha = 0.05; alpha < 1.5; alpha += 0.01) {
    int tp = 0, p = 0, tn = 0, n = 0;
    for (const auto& [b, q] : samples) {
      if (b <= 0.5) {
        ++p;
        tp += q > alpha;
      } else {
        ++n;
        tn += q <= alpha;
      }
    }
    const double score = 0.5 * (p ? double(tp) / p : 0) + 0.5 * (n ? double(tn) / n : 0);
    if (score > best_score) best_score = score, best_alpha = alpha;
  }
  std::printf("  best alpha %.2f (balanced accuracy %.1f %%); default blur_alpha %.2f\n", best_alpha,
              100 * best_score, NodeDetectorParams().blur_alpha);
  return 0;
}

sim::Pose rotationZ(double a) { return sim::Pose::fromXyzRpy(0, 0, 0, 0, 0, a); }

}  // namespace

int main(int argc, char** argv) {
  namespace po = tool_options::po;
  long long frames_option = 400, seed_option = 7;
  bool no_literal = false, calibrate_blur = false, tracking = false, verbose = false, occluders = false,
       no_start = false;
  std::string dump_dir;
  double edge_weight = -1.0, oblique_stretch = -1.0, node_spacing = 0.0, cell_outlier_ratio = -1.0;
  double margin_paper_ratio = -1.0;
  std::string mount_sigma_option;
  long long max_joint_nodes = 0, anchor_on_last_fix = -1, tilt_prior = -1, learn_exposure = -1,
            blur_fit_after_lattice = -1;
  double assumed_exposure_ms = 0.0, verify_smear_share = -1.0, solid_tiebreak_ratio = -1.0,
         occluded_cell_asymmetry = -1.0, blur_fit_outlier_sigmas = -1.0, blur_fit_max_side_shift = -1.0;
  bool other_imaging = false;
  std::string scenarios_option, camera_option = "1280x1024@2400";
  double duration_option = 20.0, lux_option = 0.0;
  po::options_description arguments("options", 120);
  arguments.add_options()
      ("frames", tool_options::rangedInteger(&frames_option, 1, 1000000, "frames")->value_name("N")->default_value(400),
       "frames of the walk")
      ("seed", tool_options::rangedInteger(&seed_option, 0, 1LL << 62, "seed")->value_name("S")->default_value(7),
       "warehouse, walk, calibration and noise seed")
      ("no-literal", po::bool_switch(&no_literal), "skip the paper's literal variant")
      ("calibrate-blur", po::bool_switch(&calibrate_blur), "calibrate the blur gate instead (see the source)")
      ("tracking", po::bool_switch(&tracking),
       "search only, predict-then-verify and both combined on the simulator's scenario walks instead")
      ("scenarios", po::value(&scenarios_option)->value_name("A,B,..."),
       "with --tracking: the scenarios (default: slow,fast,backward,crouch,standing,lowlight,mixed)")
      ("verbose", po::bool_switch(&verbose), "with --tracking: why each frame with a node was or was not tracked")
      ("edge-weight", po::value(&edge_weight)->value_name("W"),
       "with --tracking: code_reader edge_weight W instead of its default (an A/B run on the same frames)")
      ("oblique-stretch", po::value(&oblique_stretch)->value_name("S"),
       "with --tracking: code_reader oblique_stretch S instead of its default")
      ("margin-paper-ratio", po::value(&margin_paper_ratio)->value_name("R"),
       "with --tracking: code_reader margin_paper_ratio R instead of its default (0: lattices a pitch apart on a "
       "node cut by the border stay ambiguous)")
      ("node-spacing", po::value(&node_spacing)->value_name("M"),
       "with --tracking: the warehouse's node grid pitch in metres instead of 1.2 (below about 0.7 m several nodes "
       "share the reference view)")
      ("max-joint-nodes", tool_options::rangedInteger(&max_joint_nodes, 1, 6, "max-joint-nodes")->value_name("N"),
       "with --tracking: node_detector max_joint_nodes N instead of its default (1: every fix from one node)")
      ("anchor-on-last-fix", tool_options::rangedInteger(&anchor_on_last_fix, 0, 1, "anchor-on-last-fix")->value_name("0|1"),
       "with --tracking: node_detector anchor_on_last_fix instead of its default (0: every node predicted from the "
       "fused planar pose)")
      ("exposure-ms", po::value(&assumed_exposure_ms)->value_name("MS"),
       "with --tracking: node_detector exposure_s (the exposure the tracker assumes) MS / 1000 instead of the "
       "scenario's own exposure")
      ("learn-exposure", tool_options::rangedInteger(&learn_exposure, 0, 1, "learn-exposure")->value_name("0|1"),
       "with --tracking: node_detector learn_exposure instead of its default (1: the smear's exposure replaces "
       "exposure_s once measured)")
      ("verify-smear-share", po::value(&verify_smear_share)->value_name("S"),
       "with --tracking: code_reader verify_smear_share instead of its default")
      ("solid-tiebreak-ratio", po::value(&solid_tiebreak_ratio)->value_name("R"),
       "with --tracking: code_reader solid_tiebreak_ratio instead of its default (0: lattices a pitch apart that "
       "the sticker's edge does not tell apart stay ambiguous, and a lattice with the solid square on another "
       "cell is not moved)")
      ("occluded-cell-asymmetry", po::value(&occluded_cell_asymmetry)->value_name("A"),
       "with --tracking: code_reader occluded_cell_asymmetry instead of its default (0: cells partly under an "
       "occluder are kept)")
      ("blur-fit-outlier-sigmas", po::value(&blur_fit_outlier_sigmas)->value_name("K"),
       "with --tracking: code_reader blur_fit_outlier_sigmas instead of its default (0: the smeared-sticker fit "
       "is least squares, an occluder over the sticker is fitted too)")
      ("blur-fit-max-side-shift", po::value(&blur_fit_max_side_shift)->value_name("P"),
       "with --tracking: code_reader blur_fit_max_side_shift instead of its default (0: a smeared-sticker fit "
       "one side holds against the rest is kept)")
      ("blur-fit-after-lattice",
       tool_options::rangedInteger(&blur_fit_after_lattice, 0, 1, "blur-fit-after-lattice")->value_name("0|1"),
       "with --tracking: code_reader blur_fit_after_lattice instead of its default")
      ("tilt-prior", tool_options::rangedInteger(&tilt_prior, 0, 1, "tilt-prior")->value_name("0|1"),
       "with --tracking: pose_estimator use_tilt_prior instead of its default (0: each fix keeps its own tilt, not "
       "conditioned on the odometry's)")
      ("cell-outlier-ratio", po::value(&cell_outlier_ratio)->value_name("R"),
       "with --tracking: pose_estimator cell_outlier_ratio R instead of its default (0: cells dropped only for "
       "the RMS)")
      ("mount-sigma", po::value(&mount_sigma_option)->value_name("M,DEG"),
       "with --tracking: pose_estimator mount_position_sigma_m M and mount_rotation_sigma_deg DEG instead of their "
       "defaults (the benchmark's mount is off by 5 mm and 0.3 degrees in total)")
      ("dump-misses", po::value(&dump_dir)->value_name("DIR"),
       "with --tracking: write each frame with a node that got no fix (combined variant) as DIR/SCENARIO_T.png")
      ("no-start", po::bool_switch(&no_start),
       "with --tracking: no initial pose; the first node must be named by its codes (decoded or matched)")
      ("occluders", po::bool_switch(&occluders),
       "with --tracking: shoes and pallets over the floor (simulate --occluders); partial nodes count visible cells")
      ("duration", po::value(&duration_option)->value_name("S")->default_value(20.0), "with --tracking: seconds per scenario")
      ("lux", po::value(&lux_option)->value_name("L"),
       "with --tracking: this illuminance in every scenario instead of its own (exposure kept, auto gain: more noise)")
      ("other-imaging", po::bool_switch(&other_imaging),
       "with --tracking: softer optics, a noisier sensor, stronger vignetting and a brighter floor than the simulator's "
       "defaults (a domain-shift check)")
      ("camera", po::value(&camera_option)->value_name("WxH@F")->default_value(camera_option),
       "with --tracking: another camera, width x height pixels at focal length F pixels (e.g. 1920x1080@1800, "
       "640x512@1200), mounted as the reference device");
  tool_options::parseOrExit("benchmark_pipeline", argc, argv, arguments,
                            "usage: benchmark_pipeline [--frames N] [--seed S] [--no-literal] [--calibrate-blur]\n"
                            "       benchmark_pipeline --tracking [--scenarios A,B] [--duration S] [--seed S] [--no-literal] [--verbose] [--occluders] [--no-start]\n"
                            "                             [--camera WxH@F] [--other-imaging] [--lux L] [--edge-weight W]\n"
                            "                             [--oblique-stretch S] [--node-spacing M] [--max-joint-nodes N]\n"
                            "                             [--anchor-on-last-fix 0|1] [--tilt-prior 0|1] [--cell-outlier-ratio R]\n"
                            "                             [--exposure-ms MS] [--learn-exposure 0|1] [--blur-fit-after-lattice 0|1]\n"
                            "                             [--mount-sigma M,DEG] [--margin-paper-ratio R] [--dump-misses DIR]\n"
                            "                             [--solid-tiebreak-ratio R] [--occluded-cell-asymmetry A]\n\n"
                            "Times the core pipeline on one core over a simulated 1280 x 1024 walk, ours against the "
                            "paper's literal variant\non the same frames, and scores accuracy on sharp frames.\n");
  const int frames = static_cast<int>(frames_option);
  const std::uint64_t seed = static_cast<std::uint64_t>(seed_option);
  const bool literal = !no_literal;
  cv::setNumThreads(1);
  const NodeModel model;
  if (calibrate_blur) return calibrateBlur(model, frames, seed);
  if (tracking) {
    TrackingBenchmarkOptions t;
    t.seed = seed;
    t.literal = literal;
    t.verbose = verbose;
    t.dump_dir = dump_dir;
    t.edge_weight = edge_weight;
    t.oblique_stretch = oblique_stretch;
    if (margin_paper_ratio != -1.0 && !(margin_paper_ratio >= 0.0 && margin_paper_ratio <= 1.0)) {
      std::fprintf(stderr, "benchmark_pipeline: --margin-paper-ratio must be in [0, 1]\n");
      return 2;
    }
    t.margin_paper_ratio = margin_paper_ratio;
    if (node_spacing != 0.0 && !(node_spacing >= 0.2 && node_spacing <= 10.0)) {
      std::fprintf(stderr, "benchmark_pipeline: --node-spacing must be in [0.2, 10] m\n");
      return 2;
    }
    t.node_spacing_m = node_spacing;
    t.max_joint_nodes = static_cast<int>(max_joint_nodes);
    t.anchor_on_last_fix = static_cast<int>(anchor_on_last_fix);
    t.tilt_prior = static_cast<int>(tilt_prior);
    if (assumed_exposure_ms != 0.0 && !(assumed_exposure_ms > 0.0 && assumed_exposure_ms <= 100.0)) {
      std::fprintf(stderr, "benchmark_pipeline: --exposure-ms must be in (0, 100]\n");
      return 2;
    }
    t.assumed_exposure_s = assumed_exposure_ms * 1e-3;
    t.learn_exposure = static_cast<int>(learn_exposure);
    t.blur_fit_after_lattice = static_cast<int>(blur_fit_after_lattice);
    t.verify_smear_share = verify_smear_share;
    t.solid_tiebreak_ratio = solid_tiebreak_ratio;
    t.occluded_cell_asymmetry = occluded_cell_asymmetry;
    t.blur_fit_outlier_sigmas = blur_fit_outlier_sigmas;
    t.blur_fit_max_side_shift = blur_fit_max_side_shift;
    if (cell_outlier_ratio != -1.0 && cell_outlier_ratio != 0.0 &&
        !(cell_outlier_ratio >= 1.5 && cell_outlier_ratio <= 100.0)) {
      std::fprintf(stderr, "benchmark_pipeline: --cell-outlier-ratio must be 0 (off) or in [1.5, 100]\n");
      return 2;
    }
    t.cell_outlier_ratio = cell_outlier_ratio;
    if (!mount_sigma_option.empty()) {
      double m = -1, deg = -1;
      char tail = 0;
      if (std::sscanf(mount_sigma_option.c_str(), "%lf,%lf%c", &m, &deg, &tail) != 2 || !(m >= 0 && m <= 0.5) ||
          !(deg >= 0 && deg <= 10)) {
        std::fprintf(stderr,
                     "benchmark_pipeline: --mount-sigma must be M,DEG with M in [0, 0.5] m and DEG in [0, 10]\n");
        return 2;
      }
      t.mount_sigma_m = m;
      t.mount_sigma_rad = deg * M_PI / 180.0;
    }
    t.occluders = occluders;
    t.no_start = no_start;
    t.other_imaging = other_imaging;
    if (lux_option != 0.0 && !(lux_option >= 1.0 && lux_option <= 100000.0)) {
      std::fprintf(stderr, "benchmark_pipeline: --lux must be in [1, 100000]\n");
      return 2;
    }
    t.lux = lux_option;
    if (!(duration_option >= 1.0 && duration_option <= 3600.0)) {
      std::fprintf(stderr, "benchmark_pipeline: --duration must be in [1, 3600] s\n");
      return 2;
    }
    t.duration_s = duration_option;
    {
      int width = 0, height = 0;
      double focal = 0;
      char tail = 0;
      if (std::sscanf(camera_option.c_str(), "%dx%d@%lf%c", &width, &height, &focal, &tail) != 3 || width < 320 ||
          height < 240 || width > 8192 || height > 8192 || !(focal >= 100.0 && focal <= 20000.0)) {
        std::fprintf(stderr, "benchmark_pipeline: --camera '%s': give WIDTHxHEIGHT@FOCAL in pixels, e.g. 1920x1080@1800 "
                     "(320..8192 px, focal 100..20000 px)\n", camera_option.c_str());
        return 2;
      }
      t.width_px = width;
      t.height_px = height;
      t.focal_px = focal;
    }
    if (!scenarios_option.empty()) {
      t.scenarios.clear();
      std::size_t from = 0;
      while (from <= scenarios_option.size()) {
        const std::size_t comma = scenarios_option.find(',', from);
        const std::string name = scenarios_option.substr(from, comma == std::string::npos ? std::string::npos : comma - from);
        try {
          sim::scenarioByName(name);
        } catch (const std::exception& e) {
          std::fprintf(stderr, "benchmark_pipeline: --scenarios: %s\n", e.what());
          return 2;
        }
        t.scenarios.push_back(name);
        if (comma == std::string::npos) break;
        from = comma + 1;
      }
    }
    return runTrackingBenchmark(t);
  }
  sim::WarehouseOptions options;
  auto warehouse = std::make_shared<sim::Warehouse>(options, model, seed);
  const NodeMap surveyed = warehouse->surveyedMap();
  const sim::CameraIntrinsics optics = sim::CameraIntrinsics::referenceDevice();
  const sim::CameraIntrinsics calibrated = sim::perturbCalibration(optics, sim::CalibrationError(), seed);
  const CameraModel camera(sim::toCalibration(calibrated));
  sim::Renderer renderer(warehouse, optics);
  Pipeline ours(surveyed, camera, PipelineParams());
  std::unique_ptr<Pipeline> paper;
  if (literal) paper = std::make_unique<Pipeline>(surveyed, camera, PipelineParams::paperLiteral());

  // A walk along the aisles: the camera 1.0 m (+/- bob) above the floor, looking backwards 50
  // degrees below horizontal, speed varying between standing and fast walking, body sway.
  const auto aisle_nodes = warehouse->aisleNodes();
  const double rate_hz = 15.0, exposure_s = 0.003;
  Timing with_node, without_node, paper_with, paper_without;
  int sharp_whole = 0, fixes_on_sharp = 0, corner_oriented = 0, corner_right = 0, code_oriented = 0, code_right = 0;
  int misidentified = 0, identified = 0;
  int corner_alone_claimed = 0, corner_alone_right = 0, corner_alone_ambiguous = 0;
  GridFinder corner_grid_finder(surveyed.model(), GridFinderParams());
  PoseEstimator corner_estimator(surveyed.model(), &surveyed, PoseEstimatorParams());
  std::vector<double> position_errors, nees;
  double s = 0;  // arc length along the walk
  const GroundNode start = aisle_nodes.empty() ? warehouse->trueMap().nodes().front() : aisle_nodes[aisle_nodes.size() / 2];
  double heading = 0.0;  // walking along +x of the map
  cv::Vec3d position(start.x - 3.0, start.y, 0.0);
  for (int f = 0; f < frames; ++f) {
    const double t = f / rate_hz;
    // Speed cycles between ~0 (standing) and 1.6 m/s; the lateral offset wanders within the aisle.
    const double speed = 0.8 * (1.0 - std::cos(2 * M_PI * t / 9.0));
    position += cv::Vec3d(std::cos(heading), std::sin(heading), 0) * (speed / rate_hz);
    const double lateral = 0.25 * std::sin(2 * M_PI * t / 7.3);
    const double height = 1.0 + 0.02 * std::sin(2 * M_PI * t * 1.8);
    const double sway = 0.04 * std::sin(2 * M_PI * t * 0.9);
    // Looking backwards: the camera's optical axis points against the walking direction.
    const cv::Vec3d eye(position[0], start.y + lateral, height);
    const double back = heading + M_PI + sway;
    const cv::Vec3d target = eye + cv::Vec3d(std::cos(back), std::sin(back), 0) * (1.0 / std::tan(50 * M_PI / 180)) +
                             cv::Vec3d(0, 0, -1.0);
    const sim::Pose mid = sim::cameraLookingAt(eye, target, 0.03 * std::sin(2 * M_PI * t * 0.7));
    const cv::Vec3d velocity = cv::Vec3d(std::cos(heading), std::sin(heading), 0) * speed;
    const cv::Vec3d angular(0.05 * std::cos(2 * M_PI * t * 0.9), 0.1 * std::sin(2 * M_PI * t * 1.8), 0);
    const sim::ExposurePath path = sim::constantVelocityPath(mid, velocity, angular, exposure_s);
    sim::ImagingConditions conditions;
    conditions.exposure_ms = exposure_s * 1000;
    const sim::RenderedFrame frame = renderer.render(path, conditions, seed * 1000 + f);
    s += speed / rate_hz;
    // Wrap at the warehouse end.
    if (position[0] > warehouse->options().length_m - 2) position[0] = 2;

    const PipelineResult r = ours.process(frame.image);
    const bool node_visible = !frame.nodes.empty();
    (node_visible ? with_node : without_node).add(r);
    if (paper) {
      const PipelineResult rp = paper->process(frame.image);
      (node_visible ? paper_with : paper_without).add(rp);
    }
    if (!node_visible || !frame.nodes.front().whole) continue;
    const sim::NodeInView& truth = frame.nodes.front();
    const double module_px = truth.code_px / model.code_modules;
    if (truth.blur_px > 0.5 * module_px) continue;
    ++sharp_whole;
    if (!r.fix) continue;
    ++fixes_on_sharp;
    if (r.pose.node_id >= 0 && r.pose.node_id != truth.id) ++misidentified;
    if (r.pose.node_id >= 0) ++identified;
    // Nearest candidate for the position (the rotation is scored separately).
    const Pose& chosen = r.pose.camera_in_node[0];
    const cv::Vec3d true_position = truth.camera_in_node.t;
    double best = 1e9;
    int best_k = 0;
    for (int k = 0; k < 4; ++k) {
      const double e = cv::norm(r.pose.camera_in_node[k].translation - true_position);
      if (e < best) best = e, best_k = k;
    }
    position_errors.push_back(best);
    if (r.pose.oriented_by == OrientationSource::kCorner) {
      ++corner_oriented;
      corner_right += best_k == 0;
    } else if (r.pose.oriented_by == OrientationSource::kCode) {
      ++code_oriented;
      code_right += best_k == 0;
    }
    // The corner mark alone (codes ignored), on every sharp fix: the >= 99 % goal's statistic.
    {
      const NodeGrid corner_grid = corner_grid_finder.find(frame.image, r.detection.roi, camera);
      const PoseResult corner_only = corner_estimator.estimate(frame.image, camera, corner_grid);
      if (corner_only.fix && corner_only.oriented_by == OrientationSource::kCorner) {
        ++corner_alone_claimed;
        int k_best = 0;
        double e_best = 1e9;
        for (int k = 0; k < 4; ++k) {
          const double e = cv::norm(corner_only.camera_in_node[k].translation - true_position);
          if (e < e_best) e_best = e, k_best = k;
        }
        corner_alone_right += k_best == 0;
      } else if (corner_only.fix) {
        ++corner_alone_ambiguous;
      }
    }
    if (best_k == 0) {
      // NEES of the 6-dof pose: position, and the rotation error as a small angle in the node frame.
      cv::Matx33d true_r = truth.camera_in_node.R;
      cv::Vec3d dr;
      cv::Rodrigues(chosen.rotation * true_r.t(), dr);
      cv::Vec6d e(chosen.translation[0] - true_position[0], chosen.translation[1] - true_position[1],
                  chosen.translation[2] - true_position[2], dr[0], dr[1], dr[2]);
      const cv::Matx66d inv = r.pose.covariance.inv(cv::DECOMP_SVD);
      nees.push_back((e.t() * inv * e)(0));
    }
    (void)rotationZ;
    (void)chosen;
  }
  std::printf("benchmark_pipeline: %d frames of 1280 x 1024, one core (cv::setNumThreads(1)), seed %llu\n", frames,
              static_cast<unsigned long long>(seed));
  std::printf("timing (ours):\n");
  with_node.print("with a node in view");
  without_node.print("without a node");
  if (paper) {
    std::printf("timing (paper's literal variant: undistort whole frame, ORB on the full frame):\n");
    paper_with.print("with a node in view");
    paper_without.print("without a node");
  }
  std::printf("accuracy on sharp frames with a whole node in view (%d frames):\n", sharp_whole);
  std::printf("  fix rate %.1f %% (%d / %d)\n", sharp_whole ? 100.0 * fixes_on_sharp / sharp_whole : 0.0,
              fixes_on_sharp, sharp_whole);
  std::printf("  position error (camera in node, best candidate) median %.2f cm, p95 %.2f cm, max %.2f cm\n",
              100 * percentile(position_errors, 0.5), 100 * percentile(position_errors, 0.95),
              position_errors.empty() ? NAN : 100 * *std::max_element(position_errors.begin(), position_errors.end()));
  std::printf("  orientation from the corner mark: right %d / %d (%.1f %%); from codes: right %d / %d\n", corner_right,
              corner_oriented, corner_oriented ? 100.0 * corner_right / corner_oriented : 0.0, code_right, code_oriented);
  std::printf("  corner mark alone (codes ignored): right %d / %d claimed (%.1f %%), ambiguous %d\n",
              corner_alone_right, corner_alone_claimed,
              corner_alone_claimed ? 100.0 * corner_alone_right / corner_alone_claimed : 0.0, corner_alone_ambiguous);
  std::printf("  identified by codes: %d; wrong node ids reported: %d\n", identified, misidentified);
  double mean_nees = 0;
  for (double v : nees) mean_nees += v;
  if (!nees.empty()) mean_nees /= nees.size();
  std::printf("  NEES (6-dof) mean %.2f, median %.2f over %zu fixes (dimension 6)\n", mean_nees, percentile(nees, 0.5),
              nees.size());
  return 0;
}
