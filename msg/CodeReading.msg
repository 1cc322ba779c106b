# CodeReader's result for one frame (ground_node/codes), internal to the pipeline. One per frame,
# also when decoding was skipped. Carries the region it read so that PoseEstimator pairs only
# this message with the image.
std_msgs/Header header                 # the image's stamp and optical frame
NodeRegion region
bool attempted                         # false: skipped (see skipped_because)
string skipped_because                 # blurred, no_roi, disabled
bool timed_out                         # the time budget ended the search
int64 node_id                          # the id the accepted codes agree on, -1 when none
Code[] codes                           # every payload read, accepted or refused
string[] stage_names
float32[] stage_ms
uint64 image_address                   # address of the pixel buffer processed (zero-copy check)
