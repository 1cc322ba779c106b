#!/usr/bin/env python3
"""rostest: the pipeline's nodelets load, run and unload cleanly, again and again, while a bag plays.

Each cycle loads NodeDetector, CodeReader and PoseEstimator into the running manager through its
load_nodelet service, waits until NodeDetections come (frames pass every stage, tf flows into the
PoseEstimator's listener thread), lets them run a random moment more and unloads the three in a random
order. The manager must answer after every cycle and be alive at the end. Under AddressSanitizer a
callback that outlives its nodelet's members ends the manager, and the test fails."""
import random
import time
import unittest

import rospy
import rostest
from ground_node_localization.msg import NodeDetection
from nodelet.srv import NodeletList, NodeletLoad, NodeletUnload

STAGES = [("node_detector", "ground_node_localization/NodeDetector"),
          ("code_reader", "ground_node_localization/CodeReader"),
          ("pose_estimator", "ground_node_localization/PoseEstimator")]


class LoadUnload(unittest.TestCase):
    def setUp(self):
        self.manager = rospy.get_param("~manager", "ground_node_manager")
        self.cycles = int(rospy.get_param("~cycles", 20))
        self.detections = 0
        rospy.Subscriber("ground_node/detections", NodeDetection, self.on_detection, queue_size=100)
        for srv in ("load_nodelet", "unload_nodelet", "list"):
            rospy.wait_for_service("/%s/%s" % (self.manager, srv), timeout=120)
        self.load = rospy.ServiceProxy("/%s/load_nodelet" % self.manager, NodeletLoad)
        self.unload = rospy.ServiceProxy("/%s/unload_nodelet" % self.manager, NodeletUnload)
        self.list = rospy.ServiceProxy("/%s/list" % self.manager, NodeletList)

    def on_detection(self, _msg):
        self.detections += 1

    def test_load_run_unload(self):
        rng = random.Random(7)
        per_cycle = []
        for cycle in range(self.cycles):
            start = self.detections
            for name, kind in STAGES:
                ok = self.load(name="/" + name, type=kind, remap_source_args=[], remap_target_args=[],
                               my_argv=[], bond_id="").success
                self.assertTrue(ok, "cycle %d: loading %s failed" % (cycle, name))
            deadline = time.time() + 60
            while self.detections - start < 3 and time.time() < deadline:
                time.sleep(0.02)
            self.assertGreaterEqual(self.detections - start, 3, "cycle %d: no frames came through" % cycle)
            time.sleep(rng.uniform(0.0, 0.5))  # unload at a random moment of the frame and tf flow
            order = list(STAGES)
            rng.shuffle(order)
            for name, _ in order:
                self.assertTrue(self.unload(name="/" + name).success, "cycle %d: unloading %s failed" % (cycle, name))
            self.assertEqual(self.list().nodelets, [], "cycle %d: the manager still lists nodelets" % cycle)
            per_cycle.append(self.detections - start)
        print("load/unload: %d cycles, detections per cycle min %d max %d; manager alive"
              % (self.cycles, min(per_cycle), max(per_cycle)))


if __name__ == "__main__":
    rospy.init_node("test_load_unload")
    rostest.rosrun("ground_node_localization", "load_unload", LoadUnload)
