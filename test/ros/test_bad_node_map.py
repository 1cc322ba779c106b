#!/usr/bin/env python3
"""rostest: node_map.launch with a node map that does not validate stops with file, line and reason."""
import os
import subprocess
import tempfile
import unittest

import rospy
import rostest


class BadNodeMap(unittest.TestCase):
    def launch(self, text, launch_file="node_map.launch", extra=()):
        path = os.path.join(tempfile.mkdtemp(), "bad_nodes.yaml")
        with open(path, "w") as f:
            f.write(text)
        # A launch of its own under this test's master, in a namespace of its own.
        env = dict(os.environ, ROS_NAMESPACE="bad_map_%d" % os.getpid())
        proc = subprocess.run(
            ["roslaunch", "--wait", "ground_node_localization", launch_file, "node_map:=" + path, "manager:="]
            + list(extra),
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=90, universal_newlines=True)
        return path, proc.stdout

    def test_duplicate_id_stops_the_launch(self):
        path, out = self.launch("frame_id: map\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n"
                                "  - {id: 1, x: 2, y: 0, yaw: 0}\n")
        self.assertIn("%s:4: duplicate node id 1 (first at line 3)" % path, out)
        self.assertIn("REQUIRED process", out)

    def test_non_finite_coordinate_stops_the_launch(self):
        path, out = self.launch("frame_id: map\nnodes:\n  - {id: 1, x: 0, y: .nan, yaw: 0}\n")
        self.assertIn("%s:3: y must be finite" % path, out)


    def test_out_of_range_parameter_stops_the_pipeline(self):
        params = os.path.join(tempfile.mkdtemp(), "site_params.yaml")
        with open(params, "w") as f:
            f.write("node_detector:\n  decimation: 99\n")
        _, out = self.launch("frame_id: map\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n", "localization.launch",
                             ["params:=" + params, "markers:=false"])
        self.assertIn("decimation = 99", out)
        self.assertIn("REQUIRED process", out)


if __name__ == "__main__":
    rospy.init_node("test_bad_node_map")
    rostest.rosrun("ground_node_localization", "bad_node_map", BadNodeMap)
