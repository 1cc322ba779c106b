# CodeReader's result for one frame (ground_node/codes), internal to the pipeline. One per frame,
# also when decoding was skipped. Carries the region it read and the 3 x 3 grid it found (the
# codes are decoded cell by cell on it), so that PoseEstimator pairs only this message with the
# image and does not look for the grid again.
std_msgs/Header header                 # the image's stamp and optical frame
NodeRegion region
bool grid_found                        # the 3 x 3 cell pattern was found in the region
string grid_reason                     # why not (no_grid, node_at_border, ...)
string grid_detail
float32[18] grid_lattice_px            # u0 v0 .. u8 v8: cell centres in lattice order (raw pixels, one of the
                                       # node's four turns; PoseEstimator fixes the orientation)
float32 grid_code_px                   # code side that found it, raw pixels
bool grid_by_find_circles_grid         # false: the lattice fallback found it
bool grid_labelled                     # verified against a prediction: grid_lattice_px in the node's cell order
bool[9] grid_cell_found                # which cells were measured (all for a searched grid; fewer: a partial node)
uint8 grid_min_cells                   # labelled: the fewest cells a pose may come from (outlier cells dropped down to it)
float32[] grid_peaks_px                # u v pairs: correlation peaks (annotation)
bool grid_by_blur_model                # placed by the smeared-sticker fit (GridFinder::fitBlurred), not cell by cell
float32 grid_pixel_sigma_px            # > 0: each cell's image error, raw pixels (that fit's cells share one placement)
float32 grid_smear_factor              # grid_by_blur_model: the fitted smear's length over region.blur_px's (the
                                       # exposure the smear shows is region.exposure_s times this); 0 otherwise
geometry_msgs/Pose grid_prior_node_in_camera  # grid_by_blur_model: the predicted pose whose tilt the fix keeps
float32 grid_prior_tilt_sigma_rad      # its roll and pitch sigma (0: none)
bool attempted                         # false: skipped (see skipped_because)
string skipped_because                 # blurred, no_roi, disabled
bool timed_out                         # the time budget ended the search
int64 node_id                          # the id the accepted codes agree on, -1 when none
Code[] codes                           # every payload read, accepted or refused
string match_detail                    # when the codes were matched against the map (none decoded, the node not
                                       # named otherwise): the best node, its log-likelihood ratio over the
                                       # runner-up and why it was or was not taken; empty when not run
string[] stage_names
float32[] stage_ms
uint64 image_address                   # address of the pixel buffer processed (zero-copy check)
# Several nodes in view: the other predicted nodes (region.joint_node_ids) whose grids were verified
# where their predictions put them, for PoseEstimator's one PnP over all of them. Node i at i * 18, i * 9.
int64[] joint_node_ids
float32[] joint_lattice_px             # u0 v0 .. u8 v8 per node: cell centres, raw pixels, the node's cell order
bool[] joint_cell_found                # 9 per node: which cells were measured
