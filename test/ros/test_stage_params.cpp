// The .cfg files (dynamic_reconfigure) and the core's parameter structs must agree: the same
// defaults, and the .cfg ranges inside what the core accepts. No roscore needed.
#include <gtest/gtest.h>

#include "../../src/nodelets/stage_params.h"
#include "ground_node_localization/zxing_decoder.h"

using namespace ground_node_localization;

#define EXPECT_SAME_DEFAULT(field) EXPECT_EQ(from_cfg.field, core.field) << #field " differs: cfg vs core"

TEST(StageParams, NodeDetectorDefaultsAgree) {
  const NodeDetectorParams from_cfg = toParams(NodeDetectorConfig::__getDefault__());
  const NodeDetectorParams core;
  EXPECT_SAME_DEFAULT(decimation);
  EXPECT_SAME_DEFAULT(orb_max_features);
  EXPECT_SAME_DEFAULT(orb_fast_threshold);
  EXPECT_SAME_DEFAULT(orb_levels);
  EXPECT_SAME_DEFAULT(orb_scale_factor);
  EXPECT_SAME_DEFAULT(max_match_distance);
  EXPECT_SAME_DEFAULT(match_ratio);
  EXPECT_SAME_DEFAULT(reference_squeeze);
  EXPECT_SAME_DEFAULT(bright_square_fallback);
  EXPECT_SAME_DEFAULT(bright_square_min_contrast);
  EXPECT_SAME_DEFAULT(max_clusters);
  EXPECT_SAME_DEFAULT(kmeans_attempts);
  EXPECT_SAME_DEFAULT(cluster_merge_distance);
  EXPECT_SAME_DEFAULT(min_cluster_features);
  EXPECT_SAME_DEFAULT(min_node_distance_m);
  EXPECT_SAME_DEFAULT(max_node_distance_m);
  EXPECT_SAME_DEFAULT(roi_margin);
  EXPECT_SAME_DEFAULT(blur_alpha);
  EXPECT_SAME_DEFAULT(blur_gaussian_sigma_px);
  EXPECT_EQ(from_cfg.validate(), "");
}

TEST(StageParams, TrackerDefaultsAgree) {
  const TrackerParams from_cfg = trackerParams(NodeDetectorConfig::__getDefault__());
  const TrackerParams core;
  EXPECT_SAME_DEFAULT(enabled);
  EXPECT_SAME_DEFAULT(window_sigmas);
  EXPECT_SAME_DEFAULT(window_margin_px);
  EXPECT_SAME_DEFAULT(max_window_fraction);
  EXPECT_SAME_DEFAULT(exposure_s);
  EXPECT_SAME_DEFAULT(code_px_tolerance);
  EXPECT_SAME_DEFAULT(min_cells);
  EXPECT_SAME_DEFAULT(max_footprint_m);
  EXPECT_SAME_DEFAULT(height_sigma_m);
  EXPECT_SAME_DEFAULT(tilt_sigma_rad);
  EXPECT_SAME_DEFAULT(max_joint_nodes);
  EXPECT_SAME_DEFAULT(anchor_on_last_fix);
  EXPECT_FALSE(from_cfg.search_on_miss);  // the nodelets search the next frame instead
  EXPECT_EQ(from_cfg.validate(), "");
}

TEST(StageParams, CodeReaderDefaultsAgree) {
  const CodeReaderParams from_cfg = toParams(CodeReaderConfig::__getDefault__());
  const CodeReaderParams core;
  EXPECT_SAME_DEFAULT(time_budget_ms);
  EXPECT_SAME_DEFAULT(max_codes);
  EXPECT_SAME_DEFAULT(decode_blurred);
  EXPECT_SAME_DEFAULT(upscale_below_module_px);
  EXPECT_SAME_DEFAULT(edge_tolerance);
  EXPECT_SAME_DEFAULT(scan_gap_px);
  EXPECT_SAME_DEFAULT(square_deviation_deg);
  EXPECT_SAME_DEFAULT(edge_threshold);
  EXPECT_SAME_DEFAULT(grid_module_px);
  if (zxingAvailable()) {  // the cfg's default is zxing; a build without zxing-cpp falls back to libdmtx
    EXPECT_SAME_DEFAULT(decoder_backend);
    EXPECT_EQ(from_cfg.validate(), "");
  }
  EXPECT_SAME_DEFAULT(zxing_module_px);
  EXPECT_EQ(from_cfg.decoder_backend, DecoderBackend::kZxing);
  // The enum's values are the core's.
  CodeReaderConfig zxing = CodeReaderConfig::__getDefault__();
  zxing.decoder_backend = CodeReader_zxing;
  EXPECT_EQ(toParams(zxing).decoder_backend, DecoderBackend::kZxing);
  EXPECT_EQ(CodeReader_libdmtx, static_cast<int>(DecoderBackend::kLibdmtx));
  const std::string zxing_invalid = toParams(zxing).validate();
  if (zxingAvailable()) {
    EXPECT_EQ(zxing_invalid, "");
  } else {
    EXPECT_NE(zxing_invalid.find("decoder_backend"), std::string::npos) << zxing_invalid;
  }
}

TEST(StageParams, PoseEstimatorDefaultsAgree) {
  const PoseEstimatorParams from_cfg = toParams(PoseEstimatorConfig::__getDefault__());
  const PoseEstimatorParams core;
  EXPECT_SAME_DEFAULT(min_codes_to_identify);
  EXPECT_SAME_DEFAULT(normal_prior_min_difference_rad);
  EXPECT_SAME_DEFAULT(corner_std_ratio);
  EXPECT_SAME_DEFAULT(corner_window);
  EXPECT_SAME_DEFAULT(solid_cell_ratio);
  EXPECT_SAME_DEFAULT(flip_error_ratio);
  EXPECT_SAME_DEFAULT(use_normal_prior);
  EXPECT_SAME_DEFAULT(max_rms_px);
  EXPECT_SAME_DEFAULT(cell_outlier_ratio);
  EXPECT_SAME_DEFAULT(min_outlier_residual_px);
  EXPECT_SAME_DEFAULT(min_depth_m);
  EXPECT_SAME_DEFAULT(max_depth_m);
  EXPECT_SAME_DEFAULT(min_pixel_sigma_px);
  EXPECT_SAME_DEFAULT(focal_length_sigma);
  EXPECT_SAME_DEFAULT(principal_point_sigma_px);
  EXPECT_EQ(from_cfg.validate(), "");
}

TEST(StageParams, LocalizerDefaultsAgree) {
  const LocalizerParams from_cfg = localizerParams(PoseEstimatorConfig::__getDefault__());
  const LocalizerParams core;
  EXPECT_SAME_DEFAULT(keep_out_sigmas);
  EXPECT_SAME_DEFAULT(require_start_confirmation);
  EXPECT_SAME_DEFAULT(publish_unconfirmed_start);
  EXPECT_SAME_DEFAULT(odometry_timeout_s);
  EXPECT_SAME_DEFAULT(use_tilt_prior);
  EXPECT_SAME_DEFAULT(odometry_tilt_sigma_rad);
  EXPECT_SAME_DEFAULT(tilt_prior_max_sigmas);
  EXPECT_SAME_DEFAULT(max_odometry_speed_m_s);
  EXPECT_NEAR(from_cfg.max_odometry_yaw_rate_rad_s, core.max_odometry_yaw_rate_rad_s, 0.01);
  EXPECT_SAME_DEFAULT(fusion.max_fix_age_s);
  EXPECT_SAME_DEFAULT(fusion.projection_max_distance_m);
  EXPECT_SAME_DEFAULT(fusion.ambiguity_margin_m);
  EXPECT_SAME_DEFAULT(fusion.max_position_sigma_m);
  EXPECT_SAME_DEFAULT(fusion.vo_scale_error);
  EXPECT_SAME_DEFAULT(fusion.vo_heading_rw_deg_per_sqrt_s);
  EXPECT_SAME_DEFAULT(fusion.gate_mahalanobis);
  EXPECT_SAME_DEFAULT(fusion.recovery_fixes);
  EXPECT_SAME_DEFAULT(fusion.recovery_nodes);
  EXPECT_SAME_DEFAULT(fusion.min_candidate_margin);
  EXPECT_SAME_DEFAULT(keep_out_radius_m);
  EXPECT_SAME_DEFAULT(max_fix_sigma_m);
  EXPECT_SAME_DEFAULT(speed_bound_m_s);
  EXPECT_SAME_DEFAULT(low_margin_policy);
  EXPECT_SAME_DEFAULT(odometry_overrides_orientation);
  EXPECT_SAME_DEFAULT(disagreement_policy);
  EXPECT_SAME_DEFAULT(disagreement_distance_m);
  EXPECT_NEAR(from_cfg.survey.position_sigma_m, core.survey.position_sigma_m, 1e-12);
  EXPECT_NEAR(from_cfg.survey.yaw_sigma_rad, core.survey.yaw_sigma_rad, 1e-12);
  EXPECT_NEAR(from_cfg.mount.position_sigma_m, core.mount.position_sigma_m, 1e-12);
  EXPECT_NEAR(from_cfg.mount.rotation_sigma_rad, core.mount.rotation_sigma_rad, 1e-12);
  EXPECT_EQ(from_cfg.validate(), "");
  EXPECT_EQ(localizerParams(PoseEstimatorConfig::__getMin__()).validate(), "");
  EXPECT_EQ(localizerParams(PoseEstimatorConfig::__getMax__()).validate(), "");
}

TEST(StageParams, GridDefaultsAgree) {  // CodeReader's config holds PoseEstimator's grid thresholds
  const GridFinderParams from_cfg = gridParams(CodeReaderConfig::__getDefault__());
  const GridFinderParams core;
  EXPECT_SAME_DEFAULT(work_code_px);
  EXPECT_SAME_DEFAULT(opening_iterations);
  EXPECT_SAME_DEFAULT(kernel_aspect);
  EXPECT_SAME_DEFAULT(kernel_ring_ratio);
  EXPECT_SAME_DEFAULT(peak_threshold);
  EXPECT_SAME_DEFAULT(max_peaks);
  EXPECT_SAME_DEFAULT(use_find_circles_grid);
  EXPECT_SAME_DEFAULT(lattice_fallback);
  EXPECT_SAME_DEFAULT(lattice_tolerance);
  EXPECT_SAME_DEFAULT(code_size_hypotheses);
  EXPECT_SAME_DEFAULT(refine_window);
  EXPECT_SAME_DEFAULT(refine_edges);
  EXPECT_SAME_DEFAULT(oblique_stretch);
  EXPECT_SAME_DEFAULT(edge_weight);
  EXPECT_SAME_DEFAULT(margin_paper_ratio);
  EXPECT_SAME_DEFAULT(blur_fit_min_pitches);
  EXPECT_SAME_DEFAULT(blur_fit_iterations);
  EXPECT_SAME_DEFAULT(blur_fit_min_r2);
  EXPECT_SAME_DEFAULT(blur_fit_outlier_sigmas);
  EXPECT_SAME_DEFAULT(blur_fit_min_inlier_share);
  EXPECT_SAME_DEFAULT(blur_fit_max_side_shift);
  EXPECT_SAME_DEFAULT(solid_tiebreak_ratio);
  EXPECT_SAME_DEFAULT(occluded_cell_asymmetry);
  EXPECT_SAME_DEFAULT(blur_fit_sigma_px);
  EXPECT_SAME_DEFAULT(blur_fit_sigma_per_blur);
  EXPECT_EQ(from_cfg.validate(), "");
}

// Every value the reconfigure GUI offers at the ends of its sliders is one the core accepts
// (cross-field rules such as min <= max distance aside, which validate() reports by name).
TEST(StageParams, CfgRangesAreAccepted) {
  NodeDetectorConfig lo = NodeDetectorConfig::__getMin__(), hi = NodeDetectorConfig::__getMax__();
  lo.max_node_distance_m = hi.max_node_distance_m;  // keep min <= max
  hi.min_node_distance_m = lo.min_node_distance_m;
  EXPECT_EQ(toParams(lo).validate(), "");
  EXPECT_EQ(toParams(hi).validate(), "");
  EXPECT_EQ(toParams(CodeReaderConfig::__getMin__()).validate(), "");
  CodeReaderConfig code_hi = CodeReaderConfig::__getMax__();
  if (!zxingAvailable()) code_hi.decoder_backend = CodeReader_libdmtx;  // refused by design (tested above)
  EXPECT_EQ(toParams(code_hi).validate(), "");
  CodeReaderConfig glo = CodeReaderConfig::__getMin__();
  glo.lattice_fallback = true;  // one grid finder must stay on
  EXPECT_EQ(gridParams(glo).validate(), "");
  EXPECT_EQ(gridParams(CodeReaderConfig::__getMax__()).validate(), "");
  PoseEstimatorConfig plo = PoseEstimatorConfig::__getMin__(), phi = PoseEstimatorConfig::__getMax__();
  plo.max_depth_m = phi.max_depth_m;
  phi.min_depth_m = plo.min_depth_m;
  EXPECT_EQ(toParams(plo).validate(), "");
  EXPECT_EQ(toParams(phi).validate(), "");
}

// The package's own parameter file is one a site may start from: it validates against the schema
// the nodelets check at start-up, and that schema holds every .cfg parameter with its type.
TEST(StageParams, DefaultParameterFileValidates) {
  const ParamSchema schema = pipelineParamSchema();
  const std::vector<std::string> errors = checkParamFile(GNL_DEFAULT_PARAMS_YAML, schema);
  for (const std::string& e : errors) ADD_FAILURE() << e;
  EXPECT_EQ(schema.at("node_detector").params.at("decimation"), ParamType::kInt);
  EXPECT_EQ(schema.at("node_detector").params.at("tracking_enabled"), ParamType::kBool);
  EXPECT_EQ(schema.at("code_reader").params.at("oblique_stretch"), ParamType::kDouble);
  EXPECT_EQ(schema.at("pose_estimator").params.size(), PoseEstimatorConfig::__getParamDescriptions__().size());
  EXPECT_EQ(schema.at("pose_estimator").launch_args.count("tf_rate"), 1u);
}
