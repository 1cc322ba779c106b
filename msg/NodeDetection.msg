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
geometry_msgs/Point[] image_points   # the 9 cell centres, raw pixels (z = 0), cell order 0..8
float32 reprojection_error_px   # RMS
float32 focus_measure
bool sharp
float32 candidate_margin        # how clearly the chosen candidate beat the next one
float32 projection_error_m      # back-projected node centre to the map node (PROJECTED only)
string[] stage_names
float32[] stage_ms              # time per stage, same order
