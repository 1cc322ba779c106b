#!/usr/bin/env python3
"""rostest: without the mount transform (no /tf_static) no pose is published, and every frame that
would have given one says why, with an ERROR diagnostics entry naming the missing transform."""
import threading
import time
import unittest

import rospy
import rostest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseWithCovarianceStamped
from ground_node_localization.msg import NodeDetection


class MissingMount(unittest.TestCase):
    def test_no_pose_without_the_mount(self):
        lock = threading.Lock()
        reasons, poses, errors = {}, [], []

        def on_detection(d):
            with lock:
                reasons[d.reason] = reasons.get(d.reason, 0) + 1

        def on_pose(p):
            with lock:
                poses.append(p)

        def on_diagnostics(msg):
            with lock:
                for s in msg.status:
                    values = {v.key: v.value for v in s.values}
                    if s.level == DiagnosticStatus.ERROR and int(values.get("refused: missing_mount_transform", "0")):
                        errors.append(s.message)

        rospy.Subscriber("ground_node/detections", NodeDetection, on_detection, queue_size=200)
        rospy.Subscriber("ground_node/pose", PoseWithCovarianceStamped, on_pose, queue_size=200)
        rospy.Subscriber("/diagnostics", DiagnosticArray, on_diagnostics, queue_size=50)
        deadline = time.time() + 120
        while time.time() < deadline:
            with lock:
                if reasons.get("no_mount_transform", 0) >= 20 and errors:
                    break
            time.sleep(0.2)
        with lock:
            self.assertGreaterEqual(reasons.get("no_mount_transform", 0), 20, "reasons seen: %s" % reasons)
            self.assertEqual(len(poses), 0)
            self.assertTrue(errors, "no ERROR diagnostics for the missing mount")
            self.assertIn("publish the calibrated camera mount", errors[-1])


if __name__ == "__main__":
    rospy.init_node("test_missing_mount")
    rostest.rosrun("ground_node_localization", "missing_mount", MissingMount)
