#include "stage_params.h"

namespace ground_node_localization {

NodeDetectorParams toParams(const NodeDetectorConfig& c) {
  NodeDetectorParams p;
  p.decimation = c.decimation;
  p.orb_max_features = c.orb_max_features;
  p.orb_fast_threshold = c.orb_fast_threshold;
  p.orb_levels = c.orb_levels;
  p.orb_scale_factor = c.orb_scale_factor;
  p.max_match_distance = c.max_match_distance;
  p.match_ratio = c.match_ratio;
  p.reference_squeeze = c.reference_squeeze;
  p.bright_square_fallback = c.bright_square_fallback;
  p.bright_square_min_contrast = c.bright_square_min_contrast;
  p.max_clusters = c.max_clusters;
  p.kmeans_attempts = c.kmeans_attempts;
  p.cluster_merge_distance = c.cluster_merge_distance;
  p.min_cluster_features = c.min_cluster_features;
  p.min_node_distance_m = c.min_node_distance_m;
  p.max_node_distance_m = c.max_node_distance_m;
  p.roi_margin = c.roi_margin;
  p.blur_alpha = c.blur_alpha;
  p.blur_gaussian_sigma_px = c.blur_gaussian_sigma_px;
  return p;
}

TrackerParams trackerParams(const NodeDetectorConfig& c) {
  TrackerParams p;
  p.enabled = c.tracking_enabled;
  p.window_sigmas = c.window_sigmas;
  p.window_margin_px = c.window_margin_px;
  p.max_window_fraction = c.max_window_fraction;
  p.exposure_s = c.exposure_s;
  p.learn_exposure = c.learn_exposure;
  p.code_px_tolerance = c.code_px_tolerance;
  p.min_cells = c.min_cells;
  p.max_footprint_m = c.max_footprint_m;
  p.height_sigma_m = c.height_sigma_m;
  p.tilt_sigma_rad = c.tilt_sigma_rad;
  p.max_joint_nodes = c.max_joint_nodes;
  p.anchor_on_last_fix = c.anchor_on_last_fix;
  p.search_on_miss = false;
  return p;
}

CodeReaderParams toParams(const CodeReaderConfig& c) {
  CodeReaderParams p;
  p.time_budget_ms = c.time_budget_ms;
  p.max_codes = c.max_codes;
  p.decode_blurred = c.decode_blurred;
  p.upscale_below_module_px = c.upscale_below_module_px;
  p.edge_tolerance = c.edge_tolerance;
  p.scan_gap_px = c.scan_gap_px;
  p.square_deviation_deg = c.square_deviation_deg;
  p.edge_threshold = c.edge_threshold;
  p.grid_module_px = c.grid_module_px;
  p.decoder_backend = static_cast<DecoderBackend>(c.decoder_backend);
  p.zxing_module_px = c.zxing_module_px;
  p.match.enabled = c.match_codes;
  p.match.min_log_likelihood_ratio = c.match_min_log_likelihood_ratio;
  p.match.max_misfit_share = c.match_max_misfit_share;
  p.match.max_candidates = c.match_max_candidates;
  p.match.near_radius_m = c.match_near_radius_m;
  p.match.min_cell_explained = c.match_min_cell_explained;
  p.match.max_module_px = c.match_max_module_px;
  return p;
}

PoseEstimatorParams toParams(const PoseEstimatorConfig& c) {
  PoseEstimatorParams p;
  p.min_codes_to_identify = c.min_codes_to_identify;
  p.normal_prior_min_difference_rad = c.normal_prior_min_difference_rad;
  p.corner_std_ratio = c.corner_std_ratio;
  p.corner_window = c.corner_window;
  p.solid_cell_ratio = c.solid_cell_ratio;
  p.flip_error_ratio = c.flip_error_ratio;
  p.use_normal_prior = c.use_normal_prior;
  p.max_rms_px = c.max_rms_px;
  p.cell_outlier_ratio = c.cell_outlier_ratio;
  p.min_outlier_residual_px = c.min_outlier_residual_px;
  p.min_depth_m = c.min_depth_m;
  p.max_depth_m = c.max_depth_m;
  p.min_pixel_sigma_px = c.min_pixel_sigma_px;
  p.focal_length_sigma = c.focal_length_sigma;
  p.principal_point_sigma_px = c.principal_point_sigma_px;
  return p;
}

LocalizerParams localizerParams(const PoseEstimatorConfig& c) {
  LocalizerParams p;
  p.fusion.max_fix_age_s = c.max_fix_age;
  p.fusion.projection_max_distance_m = c.projection_max_distance;
  p.fusion.ambiguity_margin_m = c.ambiguity_margin;
  p.fusion.max_position_sigma_m = c.max_position_sigma;
  p.fusion.vo_scale_error = c.vo_scale_error;
  p.fusion.vo_heading_rw_deg_per_sqrt_s = c.vo_heading_rw_deg;
  p.fusion.gate_mahalanobis = c.gate_mahalanobis;
  p.fusion.recovery_fixes = c.recovery_fixes;
  p.fusion.recovery_nodes = c.recovery_nodes;
  p.fusion.min_candidate_margin = c.min_candidate_margin;
  p.keep_out_radius_m = c.keep_out_radius;
  p.keep_out_sigmas = c.keep_out_sigmas;
  p.require_start_confirmation = c.require_start_confirmation;
  p.publish_unconfirmed_start = c.publish_unconfirmed_start;
  p.odometry_timeout_s = c.odometry_timeout;
  p.use_tilt_prior = c.use_tilt_prior;
  p.odometry_tilt_sigma_rad = c.odometry_tilt_sigma;
  p.tilt_prior_max_sigmas = c.tilt_prior_max_sigmas;
  p.max_odometry_speed_m_s = c.max_odometry_speed;
  p.max_odometry_yaw_rate_rad_s = c.max_odometry_yaw_rate_deg * M_PI / 180.0;
  p.max_fix_sigma_m = c.max_fix_sigma;
  p.speed_bound_m_s = c.speed_bound;
  p.low_margin_policy = static_cast<LowMarginPolicy>(c.low_margin_policy);
  p.odometry_overrides_orientation = c.odometry_overrides_orientation;
  p.disagreement_policy = static_cast<DisagreementPolicy>(c.disagreement_policy);
  p.disagreement_distance_m = c.disagreement_distance;
  p.survey.position_sigma_m = c.survey_position_sigma_m;
  p.survey.yaw_sigma_rad = c.survey_yaw_sigma_deg * M_PI / 180.0;
  p.mount.position_sigma_m = c.mount_position_sigma_m;
  p.mount.rotation_sigma_rad = c.mount_rotation_sigma_deg * M_PI / 180.0;
  return p;
}

GridFinderParams gridParams(const CodeReaderConfig& c) {
  GridFinderParams p;
  p.work_code_px = c.work_code_px;
  p.opening_iterations = c.opening_iterations;
  p.kernel_aspect = c.kernel_aspect;
  p.kernel_ring_ratio = c.kernel_ring_ratio;
  p.peak_threshold = c.peak_threshold;
  p.max_peaks = c.max_peaks;
  p.use_find_circles_grid = c.use_find_circles_grid;
  p.lattice_fallback = c.lattice_fallback;
  p.lattice_tolerance = c.lattice_tolerance;
  p.code_size_hypotheses = c.code_size_hypotheses;
  p.refine_window = c.refine_window;
  p.refine_edges = c.refine_edges;
  p.oblique_stretch = c.oblique_stretch;
  p.edge_weight = c.edge_weight;
  p.margin_paper_ratio = c.margin_paper_ratio;
  p.blur_fit_min_pitches = c.blur_fit_min_pitches;
  p.blur_fit_after_lattice = c.blur_fit_after_lattice;
  p.verify_smear_share = c.verify_smear_share;
  p.blur_fit_iterations = c.blur_fit_iterations;
  p.blur_fit_min_r2 = c.blur_fit_min_r2;
  p.blur_fit_outlier_sigmas = c.blur_fit_outlier_sigmas;
  p.blur_fit_min_inlier_share = c.blur_fit_min_inlier_share;
  p.blur_fit_max_side_shift = c.blur_fit_max_side_shift;
  p.solid_tiebreak_ratio = c.solid_tiebreak_ratio;
  p.occluded_cell_asymmetry = c.occluded_cell_asymmetry;
  p.blur_fit_sigma_px = c.blur_fit_sigma_px;
  p.blur_fit_sigma_per_blur = c.blur_fit_sigma_per_blur;
  return p;
}

}  // namespace ground_node_localization

namespace ground_node_localization {

namespace {

template <class Config>
ParamSection cfgSection() {
  ParamSection section;
  for (const auto& d : Config::__getParamDescriptions__()) {
    ParamType type = ParamType::kString;
    if (d->type == "int") type = ParamType::kInt;
    else if (d->type == "double") type = ParamType::kDouble;
    else if (d->type == "bool") type = ParamType::kBool;
    section.params[d->name] = type;
  }
  section.launch_args["node_map"] = "node_map:=";
  section.launch_args["params_file"] = "params:=";
  return section;
}

}  // namespace

ParamSchema pipelineParamSchema() {
  ParamSchema schema;
  ParamSection detector = cfgSection<NodeDetectorConfig>();
  detector.params["reference_image"] = ParamType::kString;  // a photo of one node for ORB (default: rendered)
  detector.launch_args["image_transport"] = "image_transport:=";
  schema["node_detector"] = detector;
  schema["code_reader"] = cfgSection<CodeReaderConfig>();
  ParamSection estimator = cfgSection<PoseEstimatorConfig>();
  for (const char* arg : {"map_frame", "odom_frame", "base_frame", "tf_mode", "tf_rate", "transform_tolerance",
                          "start_node", "start_yaw_deg"})
    estimator.launch_args[arg] = std::string(arg) + ":=";
  schema["pose_estimator"] = estimator;
  ParamSection markers;  // NodeMapPublisher (markers:=true): no .cfg, private parameters only
  markers.params = {{"max_labels", ParamType::kInt},
                    {"node_diameter", ParamType::kDouble},
                    {"heading_length", ParamType::kDouble},
                    {"label_center_x", ParamType::kDouble},
                    {"label_center_y", ParamType::kDouble}};
  markers.launch_args = {{"node_map", "node_map:="}, {"map_frame", "map_frame:="},
                         {"label_radius", "label_radius:= (node_map_publisher.launch)"},
                         {"params_file", "params:="}};
  schema["node_map_publisher"] = markers;
  return schema;
}

}  // namespace ground_node_localization
