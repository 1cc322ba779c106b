// benchmark_pipeline --tracking: search only, predict-then-verify and both combined on the same
// simulated walk frames, in one run, each with its own Localizer (the fixes they feed it differ).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace ground_node_localization {

struct TrackingBenchmarkOptions {
  std::vector<std::string> scenarios{"slow", "fast", "backward", "crouch", "standing", "lowlight", "mixed"};
  double duration_s = 20.0;  ///< per scenario
  std::uint64_t seed = 7;
  bool literal = true;       ///< also time the paper's literal variant on the same frames
  bool verbose = false;      ///< one line per variant and frame with a node: prediction, verification, Localizer
  int width_px = 1280;       ///< the simulated camera (--camera WxH@F): image size and focal length,
  int height_px = 1024;      ///< the reference device by default; the calibration is perturbed alike
  double focal_px = 2400.0;
  double lux = 0.0;           ///< > 0: this illuminance instead of the scenario's (exposure kept, auto gain)
  bool other_imaging = false; ///< --other-imaging: optics, sensor and floor unlike the simulator's defaults
                              ///< (a domain-shift check of the detector, not a model of any one device)
  bool no_start = false;     ///< no operator's initial pose: every variant must name its first node itself
                             ///< (decoded or matched codes)
  bool occluders = false;    ///< shoes and pallets over the floor (simulate --occluders); partial nodes then
                             ///< count the cells the occluders leave visible
  double edge_weight = -1.0;      ///< >= 0: GridFinderParams::edge_weight instead of its default (an A/B run)
  double oblique_stretch = -1.0;  ///< >= 1: GridFinderParams::oblique_stretch instead of its default
  double margin_paper_ratio = -1.0;  ///< >= 0: GridFinderParams::margin_paper_ratio instead of its default
  double node_spacing_m = 0.0;    ///< > 0: the warehouse's node grid pitch instead of its default (several
                                  ///< nodes in view below about 0.7 m with the reference device)
  int max_joint_nodes = 0;        ///< > 0: TrackerParams::max_joint_nodes instead of its default (an A/B run)
  int anchor_on_last_fix = -1;    ///< 0 or 1: TrackerParams::anchor_on_last_fix instead of its default
  int tilt_prior = -1;            ///< 0 or 1: LocalizerParams::use_tilt_prior instead of its default
  double assumed_exposure_s = 0.0;  ///< > 0: TrackerParams::exposure_s (the exposure the tracker assumes);
                                    ///< 0: the scenario's own
  int learn_exposure = -1;        ///< 0 or 1: TrackerParams::learn_exposure instead of its default
  double solid_tiebreak_ratio = -1.0;  ///< >= 0: GridFinderParams::solid_tiebreak_ratio instead of its default
  double blur_fit_outlier_sigmas = -1.0;  ///< >= 0: GridFinderParams::blur_fit_outlier_sigmas instead of its default
  double blur_fit_max_side_shift = -1.0;  ///< >= 0: GridFinderParams::blur_fit_max_side_shift instead of its default
  double occluded_cell_asymmetry = -1.0;  ///< >= 0: GridFinderParams::occluded_cell_asymmetry instead of its default
  double verify_smear_share = -1.0;  ///< >= 0: GridFinderParams::verify_smear_share instead of its default
  int blur_fit_after_lattice = -1;  ///< 0 or 1: GridFinderParams::blur_fit_after_lattice instead of its default
  double cell_outlier_ratio = -1.0;  ///< >= 0: PoseEstimatorParams::cell_outlier_ratio instead of its default
  double mount_sigma_m = -1.0;    ///< >= 0: LocalizerParams::mount.position_sigma_m instead of its default
  double mount_sigma_rad = -1.0;  ///< >= 0: LocalizerParams::mount.rotation_sigma_rad instead of its default
  std::string dump_dir;      ///< non-empty: the frames with a node that the combined variant gave no fix for,
                             ///< as DIR/SCENARIO_T.png (with --verbose's line for the frame), to look at
};

/// Prints the figures; returns a process exit code.
int runTrackingBenchmark(const TrackingBenchmarkOptions& options);

}  // namespace ground_node_localization
