#!/usr/bin/env python3
"""rostest: a node map or a params file that does not validate stops the launch with file, line and reason."""
import os
import subprocess
import tempfile
import unittest

import rospy
import rostest


class BadNodeMap(unittest.TestCase):
    launches = 0

    def launch(self, text, launch_file="node_map.launch", extra=()):
        path = os.path.join(tempfile.mkdtemp(), "bad_nodes.yaml")
        with open(path, "w") as f:
            f.write(text)
        # A launch of its own under this test's master, in a namespace of its own: the master keeps the
        # parameters an earlier launch loaded.
        BadNodeMap.launches += 1
        env = dict(os.environ, ROS_NAMESPACE="bad_map_%d_%d" % (os.getpid(), BadNodeMap.launches))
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

    def test_out_of_range_tracker_and_fusion_parameters_stop_the_pipeline(self):
        # The tracker's (NodeDetector) and the fusion's (PoseEstimator) parameters live in the same configs but
        # are other core structs: they are checked at start-up as well, by name, not only refused by the core.
        for text, expected in (("node_detector:\n  exposure_s: 0.5\n", "exposure_s = 0.5: must be in [0, 0.1]"),
                               ("pose_estimator:\n  tilt_prior_max_sigmas: 1000.0\n",
                                "tilt_prior_max_sigmas = 1000")):
            params = self.params_file(text)
            _, out = self.launch("frame_id: map\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n", "localization.launch",
                                 ["params:=" + params, "markers:=false"])
            self.assertIn(expected, out)
            self.assertIn("REQUIRED process", out)

    def params_file(self, text):
        path = os.path.join(tempfile.mkdtemp(), "site_params.yaml")
        with open(path, "w") as f:
            f.write(text)
        return path

    def test_unknown_parameter_stops_the_pipeline(self):
        # rosparam would load the typo silently and the nodelet would run on its default.
        params = self.params_file("node_detector:\n  decimation: 2\n  tracking_enabeld: false\n")
        _, out = self.launch("frame_id: map\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n", "localization.launch",
                             ["params:=" + params, "markers:=false"])
        self.assertIn("%s:3: unknown parameter 'tracking_enabeld' of node_detector; did you mean 'tracking_enabled'?"
                      % params, out)
        self.assertIn("REQUIRED process", out)

    def test_wrong_type_and_launch_argument_keys_stop_the_pipeline(self):
        params = self.params_file("pose_estimator:\n  max_position_sigma: 5e-1\n  tf_rate: 10.0\n")
        _, out = self.launch("frame_id: map\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n", "localization.launch",
                             ["params:=" + params, "markers:=false"])
        self.assertIn("%s:2: pose_estimator/max_position_sigma must be a number, not '5e-1'" % params, out)
        self.assertIn("%s:3: pose_estimator/tf_rate is set by the launch argument tf_rate:=" % params, out)
        self.assertIn("REQUIRED process", out)

    def test_localize_bag_refuses_the_same_file(self):
        params = self.params_file("code_reader:\n  oblique_strech: 2.5\n")
        nodes = self.params_file("frame_id: map\nnodes:\n  - {id: 1, x: 0, y: 0, yaw: 0}\n")
        bag = os.path.join(tempfile.mkdtemp(), "never_read.bag")  # the file is checked first
        proc = subprocess.run(["rosrun", "ground_node_localization", "localize_bag", "--node-map", nodes, "--params",
                               params, "--out", bag + ".out.bag", "--master", bag],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=90, universal_newlines=True)
        self.assertEqual(proc.returncode, 2, proc.stdout)
        self.assertIn("%s:2: unknown parameter 'oblique_strech' of code_reader; did you mean 'oblique_stretch'?"
                      % params, proc.stdout)


if __name__ == "__main__":
    rospy.init_node("test_bad_node_map")
    rostest.rosrun("ground_node_localization", "bad_node_map", BadNodeMap)
