std_msgs/Header header          # the image's stamp and optical frame
bool has_node                   # false: no node found; reason says why
string reason                   # empty when there is a fix
int32 node_id                   # -1 when unknown
uint8 IDENTIFIED_NONE=0
uint8 IDENTIFIED_DECODED=1
uint8 IDENTIFIED_PROJECTED=2    # by back-projection with odometry
uint8 identified_by
uint8 ORIENTED_AMBIGUOUS=0
uint8 ORIENTED_CODE=1
uint8 ORIENTED_CORNER=2
uint8 ORIENTED_ODOMETRY=3
uint8 oriented_by
string[] payloads               # accepted payloads
string[] rejected_payloads      # read but refused (format, unknown id, disagreement, geometry)
geometry_msgs/Point[] image_points   # the 9 cell centres, raw pixels (z = 0), cell order 0..8 (a partial node:
                                     # the cells not measured are where the pose puts them)
float32 reprojection_error_px   # RMS
float32 focus_measure
bool sharp
float32 candidate_margin        # how clearly the chosen candidate beat the next one
float32 projection_error_m      # back-projected node centre to the map node (PROJECTED only)
uint8 FOUND_BY_NONE=0
uint8 FOUND_BY_SEARCH=1         # ORB over the frame (or the bright-square fallback)
uint8 FOUND_BY_TRACKING=2       # the predicted node verified in its window (no ORB)
uint8 found_by                  # the path that gave the region, and the fix when has_node
int32 predicted_node_id         # the node the prediction named (-1 when not tracked)
string tracking_reason          # why the frame was not tracked ("" when it was)
uint8 cells_used                # cells the pose was solved from (9; fewer for a partial node)
int64[] joint_node_ids          # several nodes in view: the other map nodes whose cells went into the same PnP
                                # (node_id's pose, relative to it; empty for a one-node fix)
string[] stage_names
float32[] stage_ms              # time per stage, same order
