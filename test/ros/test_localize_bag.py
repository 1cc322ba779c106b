#!/usr/bin/python3
"""localize_bag on a bag, checked from its output bag alone: one NodeDetection per input image (same
stamps), every ground_node/pose within max_position_error_m of /ground_truth/pose at the same stamp,
and at least min_pose_fraction * live_poses poses (live playback of the standing test bag gives 146).

rostest node (test/localize_bag.test: parameters ~bag, ~node_map, ...; localize_bag runs with --master on
rostest's master, in its private namespace), or without rostest (localize_bag starts a private master):
  test_localize_bag.py --bag B --node-map N [--localize-bag EXE] [--private-master]
                       [--max-position-error-m 0.05] [--live-poses 146] [--min-pose-fraction 0.9]
                       [--gtest_output=xml:FILE]
"""
import argparse
import math
import os
import shutil
import subprocess
import sys
import tempfile
import unittest

CONFIG = {}


def find_localize_bag():
    try:
        import roslib.packages
        found = roslib.packages.find_node("ground_node_localization", "localize_bag")
        if found:
            return found[0]
    except Exception:
        pass
    return shutil.which("localize_bag")


class LocalizeBag(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        import rosbag
        cls.workdir = tempfile.mkdtemp(prefix="localize_bag_test_")
        out = os.path.join(cls.workdir, "out.bag")
        exe = CONFIG.get("localize_bag") or find_localize_bag()
        if not exe:
            raise RuntimeError("localize_bag executable not found")
        cmd = [exe, "--node-map", CONFIG["node_map"], "--out", out, CONFIG["bag"]]
        if CONFIG.get("params"):
            cmd[1:1] = ["--params", CONFIG["params"]]
        if CONFIG.get("private_master"):
            cmd.insert(1, "--private-master")
        if CONFIG.get("master"):
            cmd.insert(1, "--master")
        run = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, universal_newlines=True,
                             timeout=280)
        cls.log = run.stdout
        sys.stdout.write(cls.log)
        cls.returncode = run.returncode
        cls.images, cls.detections, cls.poses, cls.truth = [], {}, [], {}
        with rosbag.Bag(CONFIG["bag"]) as bag:
            for _, msg, _ in bag.read_messages(topics=["/camera/image_raw"]):
                cls.images.append(msg.header.stamp.to_nsec())
        if run.returncode == 0:
            with rosbag.Bag(out) as bag:
                for topic, msg, _ in bag.read_messages():
                    if topic.endswith("ground_node/detections"):
                        cls.detections.setdefault(msg.header.stamp.to_nsec(), []).append(msg)
                    elif topic.endswith("ground_node/pose"):
                        cls.poses.append(msg)
                    elif topic == "/ground_truth/pose":
                        cls.truth[msg.header.stamp.to_nsec()] = msg

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.workdir, ignore_errors=True)

    def test_1_runs(self):
        self.assertEqual(self.returncode, 0, "localize_bag failed:\n" + self.log[-3000:])
        self.assertIn("frames/s", self.log)

    def test_2_one_detection_per_image(self):
        self.assertGreater(len(self.images), 0)
        missing = [s for s in self.images if s not in self.detections]
        repeated = [s for s, d in self.detections.items() if len(d) > 1]
        extra = [s for s in self.detections if s not in set(self.images)]
        self.assertFalse(missing, "%d of %d images without a NodeDetection" % (len(missing), len(self.images)))
        self.assertFalse(repeated, "%d stamps with several NodeDetections" % len(repeated))
        self.assertFalse(extra, "%d NodeDetections of no image" % len(extra))

    def test_3_poses_near_truth(self):
        limit = CONFIG["max_position_error_m"]
        worst = 0.0
        for p in self.poses:
            stamp = p.header.stamp.to_nsec()
            self.assertIn(stamp, self.truth, "no /ground_truth/pose at the pose stamp %d" % stamp)
            t = self.truth[stamp].pose.position
            e = math.hypot(p.pose.pose.position.x - t.x, p.pose.pose.position.y - t.y)
            worst = max(worst, e)
            self.assertLessEqual(e, limit, "pose at %.3f s is %.3f m from the truth" % (stamp * 1e-9, e))
        print("localize_bag test: %d poses, worst position error %.4f m" % (len(self.poses), worst))

    def test_4_as_many_poses_as_live(self):
        wanted = int(math.ceil(CONFIG["min_pose_fraction"] * CONFIG["live_poses"]))
        self.assertGreaterEqual(len(self.poses), wanted, "%d poses; live playback gives %d, at least %d wanted"
                                % (len(self.poses), CONFIG["live_poses"], wanted))


def main():
    if "--bag" in sys.argv:  # without rostest
        parser = argparse.ArgumentParser()
        parser.add_argument("--bag", required=True)
        parser.add_argument("--node-map", required=True)
        parser.add_argument("--localize-bag")
        parser.add_argument("--params")
        parser.add_argument("--private-master", action="store_true")
        parser.add_argument("--max-position-error-m", type=float, default=0.05)
        parser.add_argument("--live-poses", type=int, default=146)
        parser.add_argument("--min-pose-fraction", type=float, default=0.9)
        args, rest = parser.parse_known_args()
        CONFIG.update(bag=args.bag, node_map=args.node_map, localize_bag=args.localize_bag, params=args.params,
                      private_master=args.private_master, max_position_error_m=args.max_position_error_m,
                      live_poses=args.live_poses, min_pose_fraction=args.min_pose_fraction)
        import rosunit
        rosunit.unitrun("ground_node_localization", "localize_bag_standalone", LocalizeBag,
                        sysargs=[sys.argv[0]] + rest)
    else:
        import rospy
        import rostest
        rospy.init_node("test_localize_bag")
        CONFIG.update(bag=rospy.get_param("~bag"), node_map=rospy.get_param("~node_map"), master=True,
                      params=rospy.get_param("~params", ""),
                      max_position_error_m=float(rospy.get_param("~max_position_error_m", 0.05)),
                      live_poses=int(rospy.get_param("~live_poses", 146)),
                      min_pose_fraction=float(rospy.get_param("~min_pose_fraction", 0.9)))
        rostest.rosrun("ground_node_localization", "localize_bag", LocalizeBag)


if __name__ == "__main__":
    main()
