# Test parameters for bags that stand over one node the whole time (standing.bag): nothing could
# confirm the start there, so these tests of the vision and the outputs trust the first decoded node.
# The confirmation itself is tested by test_localizer and the fusion and fault rostests.
pose_estimator:
  require_start_confirmation: false
