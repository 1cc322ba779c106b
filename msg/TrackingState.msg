# PoseEstimator's state after a frame (ground_node/tracking_state), internal to the pipeline: what
# NodeDetector needs to predict where the next frame's node is (node_tracker.h). Published after
# every frame, before its NodeDetection, so that frame k is predicted from the state after k - 1.
std_msgs/Header header            # stamp of the frame it follows; frame_id: the map frame
bool trusted                      # the Localizer trusts its estimate and knows the camera height
string reason                     # why not ("" when trusted): the keep-out reasons, or no_height
float64 anchor_stamp              # the fix (or start pose) the prediction is carried from, seconds
float64[3] anchor_base_in_map     # x, y (metres), yaw (radians)
float64[9] anchor_covariance      # of x, y, yaw, row-major
float64[3] anchor_base_in_odom    # the odometry's x, y, yaw at the anchor
float64 odom_origin_z             # map z of the odom origin, metres
float64 anchor_odom_z             # the base's odom z at the anchor, metres
# The last fix's camera (node_tracker.h TrackState::camera_anchor): its node is predicted from it and the
# odometry's 3-D motion since, so that what the fix and the prediction share cancels.
bool camera_anchor                # the fields below hold the fix the anchor above was made from
int64 camera_anchor_node_id       # the node that fix measured
float64 camera_anchor_stamp       # seconds (equals anchor_stamp)
geometry_msgs/Pose camera_anchor_in_map    # the fix's camera (optical frame) in the map
float64[36] camera_anchor_covariance       # its independent part: position (m), then rotation (rad) about the map's axes, row-major
geometry_msgs/Pose camera_anchor_base_in_odom  # the odometry's full pose at that fix
float64 mount_position_sigma      # the mount's uncertainty (PoseEstimator's mount_*), metres
float64 mount_rotation_sigma      # radians
float64 vo_scale_error            # the fusion's drift model (PoseEstimator's parameters)
float64 vo_heading_rw_deg_per_sqrt_s
float64 max_fix_age               # seconds
bool start_unconfirmed            # the estimate is a published start no second node confirmed yet: tracked, but
                                  # CodeReader matches the codes on tracked frames too, since only a read node
                                  # confirms it
float64 measured_exposure_s       # the camera's exposure as the smeared-sticker fits measured it, seconds (0: none
                                  # yet); NodeDetector's blur vectors use it when learn_exposure
float64 projection_max_distance   # metres
float64 odometry_timeout          # seconds: how long NodeDetector waits for the odometry at an image stamp
uint32 track_misses               # consecutive tracked frames without a fix (NodeDetector searches after max_track_misses)
string odom_frame
string base_frame
