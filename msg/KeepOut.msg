# One worker's keep-out zone as the planner gets it inside KeepOutArray (a safety output, like
# ground_node/keep_out: the planner routes robots through whatever no VALID zone covers, and must
# treat a worker that is EMPTY or UNKNOWN as "somewhere": stop or slow per its own policy).
uint8 VALID=0    # the worker's latest keep_out is fresh and non-empty: the zone holds the wearer
uint8 EMPTY=1    # the worker's pipeline says nothing can be trusted (empty keep_out); reason says why
uint8 UNKNOWN=2  # never heard, silent for more than silent_periods tf periods, stale, or malformed; reason says which

string worker            # the worker's namespace, e.g. worker_07 (the aggregator's `workers` parameter)
uint8 state
string reason            # empty when VALID; otherwise what the planner's operator should know or fix
time last_received       # when the aggregator received the worker's latest keep_out (0: never)
float64 silent_s         # seconds since then (-1: never heard)
geometry_msgs/PolygonStamped zone  # the worker's latest keep_out (its own stamp and frame); points empty unless VALID
