#!/usr/bin/env python3
"""rostest: ground_node/markers from node_map.launch holds the map of the YAML file."""
import math
import threading
import unittest

import rospy
import rostest
import yaml
from geometry_msgs.msg import PoseWithCovarianceStamped
from visualization_msgs.msg import Marker, MarkerArray


class NodeMapMarkers(unittest.TestCase):
    def setUp(self):
        with open(rospy.get_param("~node_map")) as f:
            self.nodes = yaml.safe_load(f)["nodes"]
        self.radius = rospy.get_param("~label_radius")
        self.cond = threading.Condition()
        self.arrays = []
        self.sub = rospy.Subscriber("ground_node/markers", MarkerArray, self.on_markers)

    def on_markers(self, msg):
        with self.cond:
            self.arrays.append(msg)
            self.cond.notify_all()

    def wait_for(self, count, timeout=20.0):
        with self.cond:
            ok = self.cond.wait_for(lambda: len(self.arrays) >= count, timeout)
        self.assertTrue(ok, "expected %d MarkerArray messages, got %d" % (count, len(self.arrays)))
        return self.arrays[count - 1]

    def by_ns(self, array):
        out = {}
        for m in array.markers:
            out.setdefault(m.ns, []).append(m)
        return out

    def test_map_markers(self):
        latched = self.wait_for(1)
        ns = self.by_ns(latched)
        self.assertEqual(len(ns["nodes"]), 1)
        spheres = ns["nodes"][0]
        self.assertEqual(spheres.type, Marker.SPHERE_LIST)
        self.assertEqual(spheres.header.frame_id, "map")
        self.assertEqual(len(spheres.points), len(self.nodes))
        for p, n in zip(spheres.points, self.nodes):
            self.assertAlmostEqual(p.x, n["x"], places=6)
            self.assertAlmostEqual(p.y, n["y"], places=6)
            self.assertAlmostEqual(p.z, 0.0, places=6)
        headings = ns["headings"][0]
        self.assertEqual(headings.type, Marker.LINE_LIST)
        self.assertEqual(len(headings.points), 2 * len(self.nodes))
        for i, n in enumerate(self.nodes):
            a, b = headings.points[2 * i], headings.points[2 * i + 1]
            self.assertAlmostEqual(math.atan2(b.y - a.y, b.x - a.x), math.atan2(math.sin(n["yaw"]), math.cos(n["yaw"])),
                                   places=4)
        # Labels only near the bounding-box centre (1.2, 0.6): within 1 m are ids 2045 and 0.
        labels = sorted(m.text for m in ns.get("node_ids", []))
        self.assertEqual(labels, sorted(["2045", "0"]))

        # The wearer moves to (2.4, 1.2): labels follow, the old ones are deleted.
        pub = rospy.Publisher("ground_node/pose", PoseWithCovarianceStamped, queue_size=1, latch=True)
        pose = PoseWithCovarianceStamped()
        pose.header.frame_id = "map"
        pose.pose.pose.position.x, pose.pose.pose.position.y = 2.4, 1.2
        pose.pose.pose.orientation.w = 1.0
        pub.publish(pose)
        update = self.wait_for(2)
        added = sorted(m.text for m in update.markers if m.action == Marker.ADD)
        deleted = [m for m in update.markers if m.action == Marker.DELETE]
        self.assertEqual(added, ["58"])  # (2.4, 1.2); 377 at 1.2 m and 0 at 1.2 m are outside 1 m
        self.assertEqual(len(deleted), 1)
        self.assertFalse(any(m.ns == "nodes" for m in update.markers), "label updates must not resend the map")


if __name__ == "__main__":
    rospy.init_node("test_node_map_markers")
    rostest.rosrun("ground_node_localization", "node_map_markers", NodeMapMarkers)
