# Default parameters of the pipeline, keyed by nodelet name: the launch argument params:=FILE
# loads a file of this shape (a site's copy needs only what it changes; the rest keeps these
# defaults). Generated from cfg/*.cfg by scripts/default_params.py: edit the .cfg, then run it.
# Every value is validated at start-up; an out-of-range one stops the nodelet with its name and value.

node_detector:
  # --- orb
  decimation: 2  # ORB runs on the frame shrunk by this factor (1 = full frame, the paper) [1, 8]
  orb_max_features: 700  # ORB keypoints kept per frame [50, 10000]
  orb_fast_threshold: 12  # FAST threshold, grey levels [1, 100]
  orb_levels: 2  # ORB pyramid levels [1, 8]
  orb_scale_factor: 1.4  # ORB pyramid scale step [1.05, 2.0]
  # --- matching
  max_match_distance: 56  # Hamming distance under which a frame keypoint is a node feature [1, 256]
  match_ratio: 0.0  # Lowe ratio on the two best reference matches (0 = off) [0.0, 1.0]
  reference_squeeze: 0.6  # also match a copy of the reference squeezed to this fraction along one axis (oblique views); 0 = off [0.0, 0.95]
  # --- clustering
  max_clusters: 3  # K-means clusters (the paper: 3) [1, 3]
  kmeans_attempts: 3  # K-means restarts (seeded per frame: deterministic) [1, 10]
  cluster_merge_distance: 2.0  # clusters closer than this many times the larger cluster's RMS radius merge [0.0, 10.0]
  min_cluster_features: 12  # matched features the biggest cluster needs to go on [1, 1000]
  # --- region_of_interest
  min_node_distance_m: 0.5  # nearest camera-to-node distance searched, metres [0.1, 10.0]
  max_node_distance_m: 2.5  # farthest camera-to-node distance searched, metres [0.1, 20.0]
  roi_margin: 1.8  # ROI side = this times the sticker side estimated from the cluster [1.0, 4.0]
  # --- blurred_fallback
  bright_square_fallback: true  # when ORB finds too little in a blurred frame, look for the bright sticker itself
  bright_square_min_contrast: 0.15  # (inner - ring) / (inner + ring) mean brightness the bright square needs [0.0, 1.0]
  # --- blur_gate
  blur_alpha: 0.63  # sharp when var(Laplacian) > alpha * mean intensity (README: Blur gate) [0.0, 100.0]
  blur_gaussian_sigma_px: 0.8  # Gaussian before the Laplacian, pixels (0 = none) [0.0, 5.0]
  # --- tracking
  tracking_enabled: true  # predict-then-verify: after a trusted fix, verify the predicted node in its window instead of searching the frame (README: Tracking)
  window_sigmas: 4.0  # the window spans the node's cells over this many sigmas of the prediction; also the gate on the verified centre [1.0, 10.0]
  window_margin_px: 4.0  # added on every side of the window, raw pixels [0.0, 200.0]
  max_window_fraction: 0.35  # a window larger than this fraction of the frame: search instead [0.001, 1.0]
  exposure_s: 0.004  # exposure time, seconds, for the expected motion-blur vector [0.0, 0.1]
  learn_exposure: true  # once a smeared sticker was fitted, use the exposure its smear measured (ground_node/tracking_state measured_exposure_s) instead of exposure_s
  code_px_tolerance: 0.25  # code sides tried around the predicted one, fraction [0.05, 1.0]
  min_cells: 5  # cells a verified grid needs (fewer than 9: a node cut by the border or partly occluded) [4, 9]
  max_footprint_m: 6.0  # nodes farther than this from the camera are not predicted, metres [0.5, 50.0]
  height_sigma_m: 0.005  # uncertainty of the camera height at the last fix, metres (the odometry's scale error on a height change adds) [0.0, 1.0]
  tilt_sigma_rad: 0.003  # uncertainty of the odometry's roll and pitch, radians [0.0, 0.2]
  max_joint_nodes: 3  # several nodes in view: this many (the target and the nearest others) are verified and solved in one PnP, weighted by the survey (README: Tracking); 1: the target only [1, 6]
  anchor_on_last_fix: true  # predict the last fix's node from that fix's camera and the odometry's 3-D motion since (what they share cancels: a window of a few pixels); false: every node from the fused planar pose, the odometry's tilt and the height (README: Tracking)
  max_track_misses: 1  # consecutive tracked frames without a fix after which the next frame is searched [1, 100]

code_reader:
  enabled: true  # decode at all (off: every frame is passed on undecoded)
  time_budget_ms: 10.0  # hard limit of the DataMatrix search per frame, ms [1.0, 1000.0]
  max_codes: 2  # stop after this many symbols [1, 8]
  decode_without_grid: false  # search the whole region for codes when no grid was found
  decode_blurred: false  # decode even when the blur gate says not sharp (the paper: no)
  upscale_below_module_px: 3.0  # enlarge the ROI x2 when a module is expected smaller than this, pixels (0 = never) [0.0, 20.0]
  edge_tolerance: 0.35  # symbol edge search range: expected code side -/+ this fraction [0.0, 1.0]
  scan_gap_px: 2  # libdmtx scan gap, pixels of the searched image [1, 32]
  square_deviation_deg: 40  # libdmtx: largest deviation from a right angle, degrees [0, 89]
  grid_module_px: 4.0  # pixels per module of the cell patches libdmtx decodes once the grid is known [2.0, 12.0]
  edge_threshold: 10  # libdmtx edge threshold [1, 100]
  decoder_backend: 1  # DataMatrix decoder (the same payload checks for both; a build without zxing-cpp starts with libdmtx and warns, and refuses zxing at run time; scan_gap_px, square_deviation_deg, edge_threshold, grid_module_px are libdmtx's; zxing: 1.7-1.9x the identified fixes of libdmtx, no misreads, README): 0 = libdmtx (libdmtx, under the time budget); 1 = zxing (zxing-cpp, only in a build with libzxing-dev) [0, 1]
  zxing_module_px: 8.0  # pixels per module of the cell patches decoded with decoder_backend zxing [2.0, 16.0]
  # --- match
  match_codes: true  # when no code decodes on a searched grid and nothing else can name the node (no trusted odometry state), match the codes against every map node's and take the node that explains the pixels best
  match_min_log_likelihood_ratio: 40.0  # the best node must beat the runner-up (another node, or the same one turned) by this log-likelihood ratio, the noise taken from the best fit itself [1.0, 10000.0]
  match_max_misfit_share: 0.5  # ... and no symbol outside the map may fit better by more than this share of that ratio (a sticker missing from the map matches the node whose payload is nearest) [0.0, 1.0]
  match_max_candidates: 3000  # maps with more nodes are not matched whole (the cost grows with the map: 13 - 15 ms a frame with 300 nodes, 50 - 120 ms with 3000, one core) [1, 1000000]
  match_near_radius_m: 10.0  # on a map larger than match_max_candidates, a tracked frame's codes are matched against the nodes this near its tracked node (an unconfirmed start's; an untracked frame's are not matched) [0.1, 1000.0]
  match_min_cell_explained: 0.25  # a cell counts as a matched code when the best node's symbol explains this share of its pixel variance (a code under a shoe does not) [0.0, 1.0]
  match_max_module_px: 6.0  # only codes smaller than this many pixels per module are matched [0.5, 50.0]
  # --- grid
  work_code_px: 12.0  # the ROI is resized so that a code spans this many pixels [5.0, 40.0]
  opening_iterations: 3  # morphological opening iterations (3 x 3 kernel; the paper: 3) [0, 10]
  kernel_aspect: 0.8  # minor/major axis ratio of the kernel's ellipse [0.2, 1.0]
  kernel_ring_ratio: 1.6  # outer ring diameter / inner ellipse diameter [1.1, 3.0]
  peak_threshold: 0.45  # correlation kept above this fraction of its maximum [0.05, 0.95]
  max_peaks: 24  # strongest correlation peaks considered [9, 100]
  use_find_circles_grid: true  # try cv::findCirclesGrid first (the paper)
  lattice_fallback: true  # lattice search when findCirclesGrid fails
  lattice_tolerance: 0.25  # a peak matches a lattice node within this fraction of the pitch [0.05, 0.5]
  code_size_hypotheses: 5  # code sizes tried between the ROI's bounds [1, 7]
  refine_edges: true  # finish the sub-pixel refinement on the cells' edges (else darkness centroid)
  refine_window: 0.8  # sub-pixel refinement window, fraction of the cell pitch [0.3, 1.0]
  oblique_stretch: 1.0  # when no grid is found upright, search the region once more stretched vertically by this factor: nodes seen at a slant of about 1 / it (2.5: slants of 0.25 - 0.55, as when crouching); 1: upright only (opt-in until a planted-sticker acceptance seen with 2.5 is understood) [1.0, 4.0]
  edge_weight: 0.0  # verification: weight of the sticker's edge in the lattice score (its white margin past the outer cells, and the floor one pitch beyond them, where no cell answers); a lattice one pitch off puts the margin on the floor or those places on real cells (0: not scored; 1 is opt-in: with it the live fusion_bag_partial rostest lost a far, oblique node half under a pallet edge in 5 of 12 runs, README Known limits) [0.0, 2.0]
  solid_tiebreak_ratio: 0.75  # verification, when lattices a pitch apart fit about equally and the sticker's edge does not tell them apart (a node under an occluder or smeared): the one whose cell 0 is clearly the darkest of its cells in view (every other under this share of its darkness; the solid orientation square) is taken, if it alone is (0: off, such frames give no fix); also moves a chosen lattice whose clean solid square lies on another of its cells [0.0, 1.0]
  occluded_cell_asymmetry: 0.5  # verification: a found cell whose paper just past its code on either side (along a lattice axis) differs by more than this share of the cell's own darkness is dropped as partly under an occluder, its centre pulled towards the part in view (0: off) [0.0, 1.0]
  margin_paper_ratio: 0.8  # verification, when lattices a pitch apart fit about equally on a node cut by the border: the one whose white margin past its outer cells is paper (each point's grey at least this fraction of the paper's between the cells) and with no cell a pitch beyond is taken if it alone is; one pitch off, one or the other fails (0: never, such a frame gives no fix) [0.0, 1.0]
  blur_fit_min_pitches: 0.6  # verification: when the predicted smear is at least this many cell pitches, the whole smeared sticker is fitted first (the cells run into bands), the lattice only when that fails; 0: never (the predicted smear is the odometry's motion times exposure_s, or the exposure the smear measured: learn_exposure) [0.0, 10.0]
  verify_smear_share: 1.0  # verification: the cell kernel is smeared along this share of the predicted smear (0: unsmeared; README Known limits) [0.0, 1.0]
  blur_fit_after_lattice: true  # when the lattice fails on a smear predicted too short for that, fit the smeared sticker anyway if a smear up to 2.5 times the predicted would call for it (an exposure longer than assumed; the fit measures it and counts only when its own smear calls for it)
  blur_fit_iterations: 12  # Gauss-Newton iterations of the smeared-sticker fit [1, 50]
  blur_fit_min_r2: 0.6  # the fitted smeared sticker must explain this share of the grey levels' variance around it (of its inliers' variance when blur_fit_outlier_sigmas > 0) [0.0, 1.0]
  blur_fit_outlier_sigmas: 4.685  # > 0: the smeared-sticker fit is robust, residuals past this many robust sigmas (1.4826 x their median) weigh nothing (Tukey; 4.685 is the usual), so an occluder over part of the sticker is left out instead of fitted; 0: least squares, every pixel counts [0.0, 20.0]
  blur_fit_min_inlier_share: 0.6  # with blur_fit_outlier_sigmas > 0: at least this share of the smeared sticker's pixels must be inliers, and a cell is found only if half of its pixels are [0.0, 1.0]
  blur_fit_max_side_shift: 0.1  # > 0: the smeared-sticker fit is refused when leaving out one side of the sticker (its band past the outer codes: margin, edge, the floor beyond) would move a cell by more than this many cell pitches: that side holds the placement against the rest, as an occluder's edge taken for the sticker's end does (0: off) [0.0, 2.0]
  blur_fit_sigma_px: 0.25  # image error of a cell placed by the smeared-sticker fit, raw pixels (the covariance's floor) [0.1, 20.0]
  blur_fit_sigma_per_blur: 0.0  # added to blur_fit_sigma_px per pixel of smear (0: none) [0.0, 1.0]

pose_estimator:
  # --- identification
  min_codes_to_identify: 2  # agreeing, well-placed codes needed to take the node id from them (2: one misread never identifies) [1, 8]
  # --- orientation
  corner_std_ratio: 0.6  # corner orientation when the lowest corner std-dev is below this fraction of the second lowest [0.0, 1.0]
  corner_window: 0.6  # side of the sampled corner window, fraction of the cell size [0.2, 1.0]
  solid_cell_ratio: 0.75  # a tracked node's verified grid is refused as a pitch off when a cell other than 0 is the darkest and the next darkest has less than this share of its darkness below the paper (0: never) [0.0, 1.0]
  # --- pose
  flip_error_ratio: 1.5  # the IPPE solution with the lower RMS wins outright above this RMS ratio; else the floor-normal prior [1.0, 100.0]
  use_normal_prior: true  # resolve the planar flip with the mount's floor-normal prior
  normal_prior_min_difference_rad: 0.0  # the floor-normal prior decides the flip only when one solution's normal is this much closer, radians [0.0, 1.5]
  max_rms_px: 2.5  # RMS reprojection error above which the fix is bad_geometry, pixels [0.1, 20.0]
  cell_outlier_ratio: 0.0  # opt-in (0 = off): a verified grid drops its worst cell, down to min_cells, while that cell's reprojection residual is over this many times the fit's median residual (a code partly covered) and over min_outlier_residual_px (README: Known limits) [0.0, 100.0]
  min_outlier_residual_px: 1.0  # a cell residual under this is never an outlier (cell_outlier_ratio), pixels [0.0, 20.0]
  min_depth_m: 0.1  # a node nearer than this is bad_geometry, metres [0.0, 10.0]
  max_depth_m: 6.0  # a node farther than this is bad_geometry, metres [0.0, 100.0]
  min_pixel_sigma_px: 0.08  # floor of the image noise the covariance assumes, pixels [0.0, 5.0]
  focal_length_sigma: 0.003  # relative calibration uncertainty of fx, fy in the covariance [0.0, 0.1]
  principal_point_sigma_px: 1.5  # calibration uncertainty of cx, cy in the covariance, pixels [0.0, 20.0]
  # --- output
  survey_position_sigma_m: 0.002  # how well node positions are surveyed (covariance), metres [0.0, 0.5]
  survey_yaw_sigma_deg: 0.2  # how well node headings are surveyed (covariance), degrees [0.0, 10.0]
  mount_position_sigma_m: 0.004  # how well the camera mount's position is calibrated, sigma per axis (covariance), metres [0.0, 0.5]
  mount_rotation_sigma_deg: 0.25  # how well the camera mount's rotation is calibrated, sigma per axis (covariance), degrees [0.0, 10.0]
  # --- fusion
  max_fix_age: 20.0  # seconds after the last absolute fix beyond which no node is named by projection and keep_out empties [0.0, 3600.0]
  projection_max_distance: 0.4  # a back-projected node centre farther than this from every map node names none, metres [0.01, 5.0]
  ambiguity_margin: 0.3  # projection is ambiguous (reported, not guessed) unless the second nearest node is this much farther, metres [0.0, 5.0]
  max_position_sigma: 0.5  # position standard deviation beyond which keep_out is empty and diagnostics say ERROR, metres [0.01, 10.0]
  keep_out_radius: 0.6  # keep_out radius around the wearer before the sigma margin, metres [0.0, 10.0]
  keep_out_sigmas: 3.0  # keep_out radius = keep_out_radius + keep_out_sigmas x the position sigma (3: 98.9 % in 2-d) [1.0, 10.0]
  speed_bound: 2.0  # the keep_out sigma grows by this many metres per second since the last odometry (without odometry: since the last fix) [0.0, 10.0]
  max_fix_sigma: 0.015  # a pose whose position sigma (the fused pose's; without odometry the fix's) exceeds this is not published on ground_node/pose (the fix is still fused, weighted), metres [0.001, 1.0]
  vo_scale_error: 0.02  # odometry distance error, fraction of the path (1 sigma) [0.0, 0.5]
  vo_heading_rw_deg: 0.3  # odometry heading random walk, degrees per sqrt(s) (1 sigma) [0.0, 10.0]
  gate_mahalanobis: 4.0  # a fix farther than this (sigmas, x y yaw) from the odometry prediction is held back as doubtful [1.0, 100.0]
  recovery_fixes: 3  # doubtful fixes that agree with each other restart the fusion [2, 50]
  recovery_nodes: 2  # ... and they must come from this many different nodes [1, 10]
  min_candidate_margin: 3.0  # the prediction chooses a candidate only when it beats the next by this many sigmas [0.0, 100.0]
  low_margin_policy: 0  # what a fix whose candidate margin is too small does: 0 = hold_back (no pose); 1 = inflate (publish the best candidate with a covariance spanning the others) [0, 1]
  odometry_overrides_orientation: true  # a clear odometry prediction beats a corner orientation (a decoded code's orientation is never overridden)
  disagreement_policy: 0  # what a decoded id the odometry prediction contradicts does: 0 = trust_odometry (use the node the projection names; count a misread); 1 = refuse (no pose from that frame); 2 = trust_decoded (use the decoded node (the fusion gate may hold it back)) [0, 2]
  disagreement_distance: 0.4  # a decoded node this far from the back-projected node centre disagrees with the odometry, metres [0.01, 5.0]
  use_tilt_prior: true  # condition each fix on the odometry's roll and pitch of the base (gravity): a partial or far node's few cells barely tell a tilt of the camera from a shift of it
  odometry_tilt_sigma: 0.003  # uncertainty of the odometry's roll and pitch, radians (node_detector tilt_sigma_rad says the same to the tracker); 0: no tilt prior [0.0, 0.2]
  tilt_prior_max_sigmas: 4.0  # a fix whose tilt differs from the odometry's by more than this many sigmas of both is refused (tilt_disagrees_with_odometry: a planar flip of a few cells, a lattice a pitch off, or an odometry frame that is not level) [1.0, 20.0]
  odometry_timeout: 0.2  # a frame waits at most this long (wall time since it arrived) for odometry at its stamp, then goes on without; odometry silent longer empties keep_out until a trusted fix, seconds [0.01, 5.0]
  require_start_confirmation: true  # a start from one decoded node gives no keep_out and no map -> odom until a second node agrees with it (initialpose and start_node confirm at once); false trusts the first decoded node: no protection from a planted sticker at the start
  publish_unconfirmed_start: true  # the poses of a start not yet confirmed go out on ground_node/pose (keep_out stays empty, no tf): a wearer standing on one node has a pose; false: no pose until the start is confirmed
  max_odometry_speed: 4.0  # an odometry step faster than this is a reset (VO restart, relocation): keep_out empty until a trusted fix, metres per second [0.5, 100.0]
  max_odometry_yaw_rate_deg: 573.0  # an odometry turn faster than this is a reset, like max_odometry_speed, degrees per second [30.0, 5000.0]
  max_stamp_ahead: 0.5  # an image stamped further than this ahead of the ROS clock is refused (a camera clock running ahead), seconds [0.0, 60.0]
  max_queued_frames: 30  # frames waiting for odometry beyond this many: the oldest goes on without (counted in diagnostics) [1, 1000]
