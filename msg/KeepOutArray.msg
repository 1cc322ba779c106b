# Every expected worker's keep-out zone in one message (KeepOutAggregator, fleet.launch). One entry
# per worker of the aggregator's `workers` parameter, in that order, whether heard or not: a
# worker never vanishes from the list.
std_msgs/Header header   # stamp: when the aggregator composed it; frame_id: the zones' frame (map)
KeepOut[] workers
