# NodeDetector's result for one frame (ground_node/region), internal to the pipeline. One per
# frame, also when no node was found, so that the later stages never wait.
std_msgs/Header header                 # the image's stamp and optical frame
sensor_msgs/CameraInfo camera_info     # the calibration the frame was processed with
bool found                             # a region of interest around a node
string reason                          # why not (no_features, too_few_features, bad_image, ...); empty when found
string detail                          # human-readable addition to the reason
sensor_msgs/RegionOfInterest roi       # raw pixels, clipped to the image
float32 centre_x                       # centre of the biggest feature cluster, raw pixels
float32 centre_y
float32[] cluster_x                    # every cluster after merging, biggest first, raw pixels
float32[] cluster_y
float32[] cluster_rms_px
int32[] cluster_features
int32 feature_count                    # matched features in the biggest cluster
int32 frame_keypoints                  # ORB keypoints in the frame
int32 matched_keypoints                # of which matched the reference node
float32 sticker_px                     # estimated sticker side, raw pixels
float32 min_code_px                    # code side range the camera geometry allows, raw pixels
float32 max_code_px
float32 focus_measure                  # variance of the Laplacian in the ROI
float32 mean_intensity                 # grey levels
bool sharp                             # focus_measure > blur_alpha * mean_intensity
bool at_border                         # the unclipped ROI left the image
string[] stage_names
float32[] stage_ms
uint64 image_address                   # address of the pixel buffer processed (zero-copy check)
# Predict-then-verify (node_tracker.h): found_by FOUND_BY_TRACKING when the region is a predicted node's
# window (no ORB ran); CodeReader then verifies the predicted lattice instead of searching the region.
uint8 FOUND_BY_NONE=0
uint8 FOUND_BY_SEARCH=1
uint8 FOUND_BY_TRACKING=2
uint8 found_by
string tracking_reason                 # why the frame was searched, not tracked ("" when tracked)
int64 predicted_node_id                # -1 when not tracked
float32[18] predicted_cells_px         # u0 v0 .. u8 v8: predicted cell centres, raw pixels, the node's cell order
float32 predicted_code_px
float32[4] predicted_centre_covariance # pixels^2, row-major 2 x 2
float32 search_radius_px               # how far the grid may lie from the prediction
float32[2] blur_px                     # expected travel of a cell during the exposure, raw pixels
float32 exposure_s                     # the exposure blur_px assumes, seconds: NodeDetector's exposure_s, or the one
                                       # the smear measured (TrackingState.measured_exposure_s, learn_exposure)
bool identity_unconfirmed              # the prediction rests on an unconfirmed start (TrackingState.start_unconfirmed):
                                       # CodeReader matches the codes against the map on this tracked frame too
float32 gate_sigmas                    # the verified centre must lie within this many sigmas ...
float32 gate_floor_px                  # ... with this floor on the spread (window_margin_px)
int32 min_cells                        # cells a verified grid needs
float32[8] predicted_corners_px        # u v of the sticker's corners, node frame (-,-) (+,-) (+,+) (-,+), raw pixels
geometry_msgs/Pose predicted_node_in_camera  # the predicted pose behind the cells (optical frame): the tilt a
                                       # smeared sticker's fit keeps (GridFinder::fitBlurred)
float32 predicted_tilt_sigma_rad       # of that pose's roll and pitch against the floor (0: no pose)
# Several nodes in view (tracked frames): the other predicted nodes that CodeReader verifies beside the
# target, for one PnP over all of them (max_joint_nodes - 1 at most; empty otherwise). Node i's values
# sit at i * 18 (cells), i * 4 (covariance, window), i * 2 (blur), i (the rest); gate and min_cells as
# the target's.
int64[] joint_node_ids
float32[] joint_cells_px               # u0 v0 .. u8 v8 per node: predicted cell centres, raw pixels, its cell order
float32[] joint_code_px
float32[] joint_centre_covariance      # pixels^2, row-major 2 x 2 per node
int32[] joint_window                   # x, y, width, height per node: raw pixels, unclipped
float32[] joint_search_radius_px
float32[] joint_blur_px                # expected travel of a cell during the exposure, raw pixels, 2 per node
