#include "tracking_benchmark.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <memory>

#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "ground_node_localization/exposure_estimator.h"
#include "ground_node_localization/localizer.h"
#include "ground_node_localization/node_tracker.h"
#include "ground_node_localization/pipeline.h"
#include "ground_node_localization/sim/geometry.h"
#include "ground_node_localization/sim/renderer.h"
#include "ground_node_localization/sim/walker.h"
#include "ground_node_localization/sim/warehouse.h"
#include "tool_stats.h"

namespace ground_node_localization {

namespace {

using ground_node_localization::tool_stats::percentile;

// The odometry at `t_s` between its samples (tf's interpolation: linear, and the rotation along its axis).
Pose odometryAt(const std::vector<sim::OdometrySample>& vo, double t_s) {
  auto after = std::lower_bound(vo.begin(), vo.end(), t_s,
                                [](const sim::OdometrySample& s, double t) { return s.t_s < t; });
  if (after == vo.begin()) return sim::toCorePose(vo.front().odom_to_vest);
  if (after == vo.end()) return sim::toCorePose(vo.back().odom_to_vest);
  const sim::OdometrySample& b = *after;
  const sim::OdometrySample& a = *(after - 1);
  const double f = (t_s - a.t_s) / std::max(1e-9, b.t_s - a.t_s);
  Pose out;
  out.translation = a.odom_to_vest.t + f * (b.odom_to_vest.t - a.odom_to_vest.t);
  cv::Vec3d r;
  cv::Rodrigues(cv::Matx33d(b.odom_to_vest.R * a.odom_to_vest.R.t()), r);
  cv::Matx33d step;
  cv::Rodrigues(r * f, step);
  out.rotation = step * a.odom_to_vest.R;
  return out;
}

enum class Variant { kSearch, kTracking, kCombined };
const char* variantName(Variant v) {
  switch (v) {
    case Variant::kSearch: return "search only";
    case Variant::kTracking: return "predict-then-verify";
    default: return "combined";
  }
}

struct Score {
  int whole_frames = 0, whole_fixes = 0;      // frames with a node wholly in view, and published poses on them
  int partial_frames = 0, partial_fixes = 0;  // no whole node, one with >= 5 cells in view
  int published = 0, wrong = 0, tracked = 0, tracked_with_orb = 0;
  int joint = 0;  // published poses solved from several nodes
  // Codes matched against the map (CodeMatcher): frames it ran on, matches, matches naming a node that
  // is not in view (wrong), and its time per run.
  int match_runs = 0, matches = 0, matches_wrong = 0;
  std::vector<double> match_ms;
  std::vector<double> errors_m, nees2, ms_with_node, ms_all, sigmas_m;
  // Re-acquisition: from the first frame with a node (whole or partial) that gave no pose after one that
  // did, to the next pose, seconds.
  std::vector<double> reacquire_s;
  double missed_since_s = -1.0;
  bool had_fix = false;
  void merge(const Score& o) {
    whole_frames += o.whole_frames, whole_fixes += o.whole_fixes, partial_frames += o.partial_frames;
    partial_fixes += o.partial_fixes, published += o.published, wrong += o.wrong, tracked += o.tracked;
    tracked_with_orb += o.tracked_with_orb, joint += o.joint;
    match_runs += o.match_runs, matches += o.matches, matches_wrong += o.matches_wrong;
    match_ms.insert(match_ms.end(), o.match_ms.begin(), o.match_ms.end());
    auto append = [](std::vector<double>* to, const std::vector<double>& from) { to->insert(to->end(), from.begin(), from.end()); };
    append(&errors_m, o.errors_m);
    append(&nees2, o.nees2);
    append(&sigmas_m, o.sigmas_m);
    append(&ms_with_node, o.ms_with_node);
    append(&ms_all, o.ms_all);
    append(&reacquire_s, o.reacquire_s);
  }
  void frameWithNode(double stamp_s, bool fixed) {
    if (fixed) {
      if (missed_since_s >= 0) reacquire_s.push_back(stamp_s - missed_since_s);
      missed_since_s = -1.0;
      had_fix = true;
    } else if (had_fix && missed_since_s < 0) {
      missed_since_s = stamp_s;
    }
  }
};

void printScore(const char* label, const Score& s, double literal_median_ms, double literal_p99_ms) {
  double nees_mean = 0;
  for (double v : s.nees2) nees_mean += v;
  if (!s.nees2.empty()) nees_mean /= s.nees2.size();
  const double median = percentile(s.ms_with_node, 0.5), p99 = percentile(s.ms_with_node, 0.99);
  std::printf("  %-20s whole %5.1f %% (%d / %d)  partial>=5 cells %5.1f %% (%d / %d)  wrong %d  error median %.2f cm "
              "max %.2f cm  NEES/2 %.2f  ms with a node median %.2f p99 %.2f",
              label, s.whole_frames ? 100.0 * s.whole_fixes / s.whole_frames : 0.0, s.whole_fixes, s.whole_frames,
              s.partial_frames ? 100.0 * s.partial_fixes / s.partial_frames : 0.0, s.partial_fixes, s.partial_frames,
              s.wrong, 100 * percentile(s.errors_m, 0.5),
              s.errors_m.empty() ? NAN : 100 * *std::max_element(s.errors_m.begin(), s.errors_m.end()), nees_mean / 2.0,
              median, p99);
  if (literal_median_ms > 0)
    std::printf(" (x%.2f, x%.2f of the literal variant)", median / literal_median_ms, p99 / literal_p99_ms);
  std::printf("  tracked %d (ORB on %d)", s.tracked, s.tracked_with_orb);
  std::printf("  sigma median %.2f cm", 100 * percentile(s.sigmas_m, 0.5));
  if (s.joint > 0) std::printf("  from several nodes %d", s.joint);
  if (s.match_runs > 0)
    std::printf("  codes matched against the map on %d frames: %d matches, %d wrong, %.1f ms median, %.1f ms max",
                s.match_runs, s.matches, s.matches_wrong, percentile(s.match_ms, 0.5),
                *std::max_element(s.match_ms.begin(), s.match_ms.end()));
  if (!s.reacquire_s.empty())
    std::printf("  re-acquired after %zu misses in median %.2f s, p90 %.2f s, max %.2f s", s.reacquire_s.size(),
                percentile(s.reacquire_s, 0.5), percentile(s.reacquire_s, 0.9),
                *std::max_element(s.reacquire_s.begin(), s.reacquire_s.end()));
  std::printf("\n");
}

// The sticker's image foreshortening: the ratio of the singular values of its mean side vectors
// (1: seen square-on, 0.3: squashed to 0.3 along one direction).
// The used cell farthest from its rendered centre, in cell pitches (a lattice one pitch off shows as about
// 1); -1 without a fix or without the fix's node in the frame.
double worstCellPitches(const PipelineResult& r, const sim::RenderedFrame& frame, long long node_id) {
  if (!r.fix) return -1.0;
  for (const auto& n : frame.nodes) {
    if (n.id != node_id) continue;
    const double pitch_px = 0.25 * (cv::norm(n.cell_centres[1] - n.cell_centres[0]) +
                                    cv::norm(n.cell_centres[2] - n.cell_centres[1]) +
                                    cv::norm(n.cell_centres[3] - n.cell_centres[0]) +
                                    cv::norm(n.cell_centres[6] - n.cell_centres[3]));
    double worst = 0.0;
    for (int k = 0; k < 9; ++k)
      if (r.pose.cells_used[k])
        worst = std::max(worst, cv::norm(cv::Vec2d(r.pose.image_points[k].x, r.pose.image_points[k].y) -
                                         n.cell_centres[k]));
    return worst / std::max(1e-9, pitch_px);
  }
  return -1.0;
}

double stickerAspect(const sim::NodeInView& n) {
  const cv::Vec2d u = 0.5 * ((n.sticker_corners[1] - n.sticker_corners[0]) + (n.sticker_corners[2] - n.sticker_corners[3]));
  const cv::Vec2d v = 0.5 * ((n.sticker_corners[3] - n.sticker_corners[0]) + (n.sticker_corners[2] - n.sticker_corners[1]));
  cv::Mat w;
  cv::SVD::compute(cv::Mat(cv::Matx22d(u[0], v[0], u[1], v[1])), w);
  return w.at<double>(1) / std::max(1e-9, w.at<double>(0));
}

// How far the predicted target node's origin lies from its true image position, raw pixels (NaN without
// a target or when the node is not rendered in the frame).
double predictionOffsetPx(const TrackPrediction& prediction, const sim::RenderedFrame& frame) {
  const PredictedNode* target = prediction.targetNode();
  if (!target) return NAN;
  for (const auto& n : frame.nodes)
    if (n.id == target->node_id) return cv::norm(cv::Vec2d(target->centre_px.x, target->centre_px.y) - n.centre);
  return NAN;
}

bool hasStage(const PipelineResult& r, const std::string& prefix) {
  for (const auto& t : r.times)
    if (t.name.rfind(prefix, 0) == 0) return true;
  for (const auto& t : r.detection.times)
    if (("detect." + t.name).rfind(prefix, 0) == 0) return true;
  return false;
}

}  // namespace

int runTrackingBenchmark(const TrackingBenchmarkOptions& options) {
  cv::setNumThreads(1);
  const NodeModel model;
  const Variant variants[3] = {Variant::kSearch, Variant::kTracking, Variant::kCombined};
  std::map<int, Score> totals;
  std::vector<double> literal_all;
  std::printf("benchmark_pipeline --tracking: %zu scenarios x %.0f s at 15 frames/s, %d x %d (f %.0f px), one core, seed "
              "%llu\n",
              options.scenarios.size(), options.duration_s, options.width_px, options.height_px, options.focal_px,
              static_cast<unsigned long long>(options.seed));
  if (options.lux > 0) std::printf("  --lux: %.0f lux in every scenario (its exposure, auto gain)\n", options.lux);
  if (options.other_imaging)
    std::printf("  --other-imaging: optics blur 1.2 px, read noise 14 e-, 0.4 e-/(lux ms), vignetting 0.5, black level "
                "10 DN, floor albedo 0.55\n");
  std::printf("  (a fix = a published pose; every variant starts from the same initial pose and runs its own "
              "Localizer)\n");
  for (const std::string& name : options.scenarios) {
    const sim::Scenario scenario = sim::scenarioByName(name);
    sim::WarehouseOptions world;
    if (options.node_spacing_m > 0) world.node_spacing_m = options.node_spacing_m;
    auto warehouse = std::make_shared<sim::Warehouse>(world, model, options.seed);
    const NodeMap surveyed = warehouse->surveyedMap();
    const sim::CameraIntrinsics optics =
        sim::CameraIntrinsics::referenceDevice(options.width_px, options.height_px, options.focal_px);
    const CameraModel camera(sim::toCalibration(sim::perturbCalibration(optics, sim::CalibrationError(), options.seed)));
    sim::FloorStyle floor_style;
    sim::ImagingConditions conditions = scenario.conditions;
    if (options.lux > 0) conditions.illuminance_lux = options.lux;
    if (options.other_imaging) {
      // Softer optics, a noisier and less sensitive sensor, stronger vignetting, a brighter floor (less
      // sticker contrast): every figure differs from what the detector was developed on.
      conditions.optics_blur_px = 1.2;
      conditions.read_noise_electrons = 14.0;
      conditions.electrons_per_lux_ms = 0.4;
      conditions.vignetting = 0.5;
      conditions.black_level_dn = 10.0;
      floor_style.base_albedo = 0.55;
    }
    sim::Renderer renderer(warehouse, optics, floor_style);
    sim::WalkOptions walk_options;
    walk_options.duration_s = options.duration_s;
    const sim::Walk walk(*warehouse, scenario, walk_options, options.seed);
    const std::vector<sim::OdometrySample> vo = sim::simulateOdometry(walk, sim::OdometryOptions(), options.seed);
    // The mount as a user calibrates it: off by 5 mm and 0.3 degrees (ground-node.md), as in simulate's bags.
    const Pose camera_in_base =
        sim::toCorePose(sim::perturbPose(walk_options.mount, sim::kMountErrorM, sim::kMountErrorRad, options.seed));
    const double exposure_s = scenario.conditions.exposure_ms * 1e-3;  // --other-imaging keeps the exposure
    const std::vector<sim::FloorOccluder> pallets =
        options.occluders ? sim::palletOccluders(*warehouse, walk.startNodeId()) : std::vector<sim::FloorOccluder>();

    PipelineParams params[3];
    std::unique_ptr<Pipeline> pipelines[3];
    std::unique_ptr<Localizer> localizers[3];
    ExposureEstimator exposures[3];  // as PoseEstimator measures it from the smeared stickers fitted
    for (int v = 0; v < 3; ++v) {
      params[v].tracker.exposure_s = options.assumed_exposure_s > 0 ? options.assumed_exposure_s : exposure_s;
      if (options.learn_exposure >= 0) params[v].tracker.learn_exposure = options.learn_exposure == 1;
      if (options.verify_smear_share >= 0) params[v].grid.verify_smear_share = options.verify_smear_share;
      if (options.solid_tiebreak_ratio >= 0) params[v].grid.solid_tiebreak_ratio = options.solid_tiebreak_ratio;
      if (options.occluded_cell_asymmetry >= 0)
        params[v].grid.occluded_cell_asymmetry = options.occluded_cell_asymmetry;
      if (options.blur_fit_outlier_sigmas >= 0)
        params[v].grid.blur_fit_outlier_sigmas = options.blur_fit_outlier_sigmas;
      if (options.blur_fit_max_side_shift >= 0)
        params[v].grid.blur_fit_max_side_shift = options.blur_fit_max_side_shift;
      if (options.blur_fit_after_lattice >= 0) params[v].grid.blur_fit_after_lattice = options.blur_fit_after_lattice == 1;
      params[v].tracker.search_on_miss = variants[v] == Variant::kCombined;
      if (options.edge_weight >= 0) params[v].grid.edge_weight = options.edge_weight;
      if (options.oblique_stretch >= 1) params[v].grid.oblique_stretch = options.oblique_stretch;
      if (options.margin_paper_ratio >= 0) params[v].grid.margin_paper_ratio = options.margin_paper_ratio;
      if (options.max_joint_nodes > 0) params[v].tracker.max_joint_nodes = options.max_joint_nodes;
      if (options.anchor_on_last_fix >= 0) params[v].tracker.anchor_on_last_fix = options.anchor_on_last_fix == 1;
      if (options.cell_outlier_ratio >= 0) params[v].estimator.cell_outlier_ratio = options.cell_outlier_ratio;
      pipelines[v] = std::make_unique<Pipeline>(surveyed, camera, params[v]);
      LocalizerParams localizer_params;
      if (options.tilt_prior >= 0) localizer_params.use_tilt_prior = options.tilt_prior == 1;
      if (options.mount_sigma_m >= 0) localizer_params.mount.position_sigma_m = options.mount_sigma_m;
      if (options.mount_sigma_rad >= 0) localizer_params.mount.rotation_sigma_rad = options.mount_sigma_rad;
      localizers[v] = std::make_unique<Localizer>(surveyed, localizer_params);
    }
    std::unique_ptr<Pipeline> literal;
    if (options.literal) literal = std::make_unique<Pipeline>(surveyed, camera, PipelineParams::paperLiteral());
    Score scores[3];
    std::vector<double> literal_ms;
    std::size_t next_vo = 0;
    bool initialised = false;
    double previous_stamp = -1.0;
    const int frames = static_cast<int>(std::floor((options.duration_s - exposure_s) * 15.0)) + 1;
    for (int k = 0; k < frames; ++k) {
      const double start = k / 15.0, mid = start + 0.5 * exposure_s;
      const sim::ExposurePath path = [&](double f) { return walk.cameraInMap(start + f * exposure_s); };
      std::vector<sim::FloorOccluder> occluders = pallets;
      if (options.occluders) {
        const std::vector<sim::FloorOccluder> feet = walk.feetAt(mid);
        occluders.insert(occluders.end(), feet.begin(), feet.end());
      }
      const sim::RenderedFrame frame =
          renderer.render(path, conditions, sim::mixSeed(options.seed, 0xbe7c, k), occluders);
      const Pose odom = odometryAt(vo, mid);
      const Pose odom_before = odometryAt(vo, mid - 1.0 / 30.0);
      for (; next_vo < vo.size() && vo[next_vo].t_s <= mid; ++next_vo)
        for (auto& l : localizers) l->observeOdometry(vo[next_vo].t_s, sim::toCorePose(vo[next_vo].odom_to_vest));
      if (!initialised && !options.no_start) {
        // An operator's initial pose at the first frame, for every variant alike.
        const sim::Pose vest = walk.vestInMap(mid);
        const Pose2D truth{vest.t[0], vest.t[1], vest.yaw()};
        for (auto& l : localizers) l->setInitialPose(mid, truth, cv::Matx33d::diag({1e-4, 1e-4, 1e-4}), odom);
        initialised = true;
      }
      // Truth: a node wholly in view (and, with occluders, all nine codes visible), else one with at
      // least five codes visible: whole in the image (its four corners, as evaluate counts them) and not
      // covered by an occluder.
      const sim::NodeInView* whole = nullptr;
      bool partial = false;
      std::map<long long, int> visible;  // cells visible, per node
      for (const sim::NodeCells& c : renderer.cellsInView(path, occluders))
        visible[c.id] = __builtin_popcount(c.visible_mask);
      for (const auto& n : frame.nodes) {
        const auto v = visible.find(n.id);
        const int cells = v == visible.end() ? 0 : v->second;
        if (n.whole && !whole && (!options.occluders || cells == 9)) whole = &n;
        partial = partial || (!n.whole && cells >= 5) || (n.whole && cells >= 5 && cells < 9);
      }
      if (whole) partial = false;
      const sim::Pose vest_truth = walk.vestInMap(mid);
      if (literal) {
        const PipelineResult r = literal->process(frame.image);
        if (!frame.nodes.empty()) literal_ms.push_back(r.total_ms);
      }
      for (int v = 0; v < 3; ++v) {
        Score& s = scores[v];
        Localizer& localizer = *localizers[v];
        Stopwatch watch;
        TrackPrediction prediction;
        const bool use_tracking = variants[v] != Variant::kSearch;
        TrackState state = localizer.trackState(previous_stamp);
        if (use_tracking) {
          state.measured_exposure_s = exposures[v].exposureS();
          prediction = predictNodes(state, mid, odom, &odom_before, 1.0 / 30.0, camera_in_base, camera, surveyed,
                                    params[v].tracker);
        }
        PipelineResult r;
        // Predict-then-verify alone searches only to acquire (no trusted track yet); with a track it
        // verifies the predicted node or gives nothing.
        const bool acquiring = prediction.reason.rfind("untrusted", 0) == 0;
        const bool run = variants[v] != Variant::kTracking || prediction.valid || acquiring;
        // Search alone: a trusted Localizer names the searched node by projection, so the codes are
        // matched against the map only while it is not (as the nodelets do).
        if (run) r = pipelines[v]->process(frame.image, use_tracking && !acquiring ? &prediction : nullptr, state.trusted);
        const double ms = watch.elapsedMs();
        s.ms_all.push_back(ms);
        if (!frame.nodes.empty()) s.ms_with_node.push_back(ms);
        if (r.found_by == FoundBy::kTracking) {
          if (r.pose.grid.by_blur_model) exposures[v].observe(prediction.exposure_s, r.pose.grid.smear_factor);
          ++s.tracked;
          s.tracked_with_orb += hasStage(r, "detect.orb");
        }
        if (whole) ++s.whole_frames;
        if (partial) ++s.partial_frames;
        if (r.codes.match.attempted) {
          ++s.match_runs;
          for (const StageTime& t : r.codes.times)
            if (t.name == "code_match") s.match_ms.push_back(t.ms);
          if (r.codes.match.matched) {
            ++s.matches;
            const bool in_view = std::any_of(frame.nodes.begin(), frame.nodes.end(), [&](const sim::NodeInView& n) {
              return n.id == r.codes.match.node_id;
            });
            s.matches_wrong += !in_view;
          }
        }
        LocalizerResult out;
        if (r.fix) out = localizer.process({mid, &r.pose, camera_in_base, true, odom});
        // The published pose's error (NaN when none was published), for the verbose line.
        double published_error_m = NAN;
        if (r.fix && out.reason.empty())
          published_error_m = std::hypot(out.base_in_map.translation[0] - vest_truth.t[0],
                                         out.base_in_map.translation[1] - vest_truth.t[1]);
        if (options.verbose && (whole || partial || r.fix))
          std::printf("  frame %s t %.2f %s pred %s (%zu nodes predicted, most cells in view %d) tracked %d fix %d "
                      "error %.2f cm cells %d (worst %.2f pitch)%s%s fix alone %.2f cm sigma %.2f cm reason %s/%s loc %s [%s] "
                      "true code %.1f px blur %.1f px (predicted %.1f) aspect %.2f "
                      "prediction off %.1f px (sigma %.1f)\n",
                      variantName(variants[v]), mid, whole ? "whole" : partial ? "partial" : "few-cells",
                      prediction.valid ? "valid" : prediction.reason.c_str(), prediction.nodes.size(),
                      prediction.nodes.empty() ? 0 : std::max_element(prediction.nodes.begin(), prediction.nodes.end(),
                                                                      [](const PredictedNode& a, const PredictedNode& b) {
                                                                        return a.cells_in_view < b.cells_in_view;
                                                                      })->cells_in_view,
                      r.found_by == FoundBy::kTracking, r.fix, 100 * published_error_m, r.fix ? r.pose.cellsUsed() : 0,
                      worstCellPitches(r, frame, out.node_id), r.fix && r.pose.grid.by_blur_model ? " smeared" : "",
                      out.tilt_prior_used ? " tilt-prior" : "", r.fix && !out.candidates.empty()
                          ? 100 * std::hypot(out.candidates[0].translation[0] - vest_truth.t[0],
                                             out.candidates[0].translation[1] - vest_truth.t[1])
                          : NAN,
                      r.fix ? 100 * out.fix_sigma_m : NAN,
                      reasonName(r.reason), r.tracking_reason.c_str(),
                      out.reason.c_str(), r.detail.c_str(), whole ? whole->code_px : 0.0, whole ? whole->blur_px : 0.0,
                      prediction.targetNode() ? cv::norm(prediction.targetNode()->blur_px) : 0.0,
                      whole ? stickerAspect(*whole) : 0.0, predictionOffsetPx(prediction, frame),
                      prediction.targetNode() ? std::sqrt(std::max(prediction.targetNode()->centre_covariance(0, 0),
                                                                   prediction.targetNode()->centre_covariance(1, 1)))
                                              : NAN);
        if (whole || partial) s.frameWithNode(mid, r.fix && out.reason.empty());
        if (!options.dump_dir.empty() && variants[v] == Variant::kCombined && (whole || partial) &&
            !(r.fix && out.reason.empty())) {
          char file[64];
          std::snprintf(file, sizeof file, "/%s_%06.2f.png", name.c_str(), mid);
          cv::imwrite(options.dump_dir + file, frame.image);
        }
        if (!r.fix) continue;
        if (!out.reason.empty()) continue;
        ++s.published;
        if (whole) ++s.whole_fixes;
        if (partial) ++s.partial_fixes;
        const double dx = out.base_in_map.translation[0] - vest_truth.t[0];
        const double dy = out.base_in_map.translation[1] - vest_truth.t[1];
        const double error = std::hypot(dx, dy);
        bool in_view = false;
        for (const auto& n : frame.nodes) in_view = in_view || n.id == out.node_id;
        if (!in_view || error > 0.1) ++s.wrong;
        s.errors_m.push_back(error);
        const cv::Matx22d c(out.covariance(0, 0), out.covariance(0, 1), out.covariance(1, 0), out.covariance(1, 1));
        const cv::Vec2d e(dx, dy);
        s.nees2.push_back((e.t() * c.inv() * e)(0));
        s.sigmas_m.push_back(largestPositionSigma(c(0, 0), c(0, 1), c(1, 1)));
        s.joint += !r.pose.joint_node_ids.empty();
      }
      previous_stamp = mid;
    }
    const double lit_median = percentile(literal_ms, 0.5), lit_p99 = percentile(literal_ms, 0.99);
    std::printf("%s (%d frames)%s\n", name.c_str(), frames,
                literal ? (" literal variant with a node: median " + std::to_string(lit_median) + " ms").c_str() : "");
    for (int v = 0; v < 3; ++v) {
      printScore(variantName(variants[v]), scores[v], literal ? lit_median : 0, lit_p99);
      totals[v].merge(scores[v]);
    }
    literal_all.insert(literal_all.end(), literal_ms.begin(), literal_ms.end());
  }
  std::printf("all scenarios:\n");
  const double lit_median = percentile(literal_all, 0.5), lit_p99 = percentile(literal_all, 0.99);
  if (options.literal) std::printf("  literal variant with a node: median %.2f ms p99 %.2f ms\n", lit_median, lit_p99);
  for (int v = 0; v < 3; ++v) printScore(variantName(variants[v]), totals[v], options.literal ? lit_median : 0, lit_p99);
  return 0;
}

}  // namespace ground_node_localization
