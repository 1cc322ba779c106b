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
