#!/usr/bin/python3
"""localize_bag on the raw, PNG and JPEG versions of one simulated walk (simulate --compressed, same seed):

- the PNG bag's frames decode to the raw bag's pixels (the premise of what follows);
- PNG gives the raw bag's result exactly (CodeReader's wall-clock time_budget_ms raised to --time-budget-ms,
  1000: with the default 10 ms a loaded machine cuts some decodes short, and two runs of one bag, raw or
  not, can then differ in how a frame's node was named): one NodeDetection per image with the same stamps, the same
  has_node / node_id / identified_by / oriented_by per frame, and the same ground_node/pose at the same
  stamps (position and orientation equal within 1e-9: the pipeline is deterministic on equal pixels);
- JPEG keeps at least --min-jpeg-fraction of the raw fixes (stamps with a pose in both), and none of its
  fixes is wrong: more than --wrong-position-m (0.15) or --wrong-heading-deg (10) off /ground_truth/pose
  at its stamp (the evaluate report's definition of a wrong fix).

  test_compressed_bag.py --raw B --png B --jpeg B --node-map N [--localize-bag EXE] [--params YAML]
                         [--min-jpeg-fraction 0.95] [--gtest_output=xml:FILE]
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
RUNS = {}


def yaw_of(q):
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def localize(name, bag):
    """Runs localize_bag on bag once per test run; {detections: {stamp: msg}, poses: {stamp: msg}, truth}."""
    if name in RUNS:
        return RUNS[name]
    import rosbag
    out = os.path.join(CONFIG["workdir"], name + ".bag")
    cmd = [CONFIG["localize_bag"], "--quiet", "--node-map", CONFIG["node_map"], "--out", out, "--params",
           CONFIG["params_file"]]
    if name != "raw":
        cmd += ["--image-topic", "/camera/image_raw/compressed"]
    cmd.append(bag)
    run = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, universal_newlines=True, timeout=280)
    result = {"returncode": run.returncode, "log": run.stdout, "detections": {}, "poses": {}, "truth": {}}
    summary = [l for l in run.stdout.splitlines() if "frames/s" in l]
    print("%s: %s" % (name, summary[-1] if summary else run.stdout[-2000:]))
    if run.returncode == 0:
        with rosbag.Bag(out) as b:
            for topic, msg, _ in b.read_messages():
                stamp = msg.header.stamp.to_nsec() if hasattr(msg, "header") else None
                if topic == "/ground_node/detections":
                    result["detections"].setdefault(stamp, []).append(msg)
                elif topic == "/ground_node/pose":
                    result["poses"][stamp] = msg
                elif topic == "/ground_truth/pose":
                    result["truth"][stamp] = msg
    RUNS[name] = result
    return result


def image_stamps(bag, topic):
    import rosbag
    with rosbag.Bag(bag) as b:
        return [m.header.stamp.to_nsec() for _, m, _ in b.read_messages(topics=[topic])]


class CompressedBag(unittest.TestCase):
    def check_ran(self, name, bag):
        r = localize(name, bag)
        self.assertEqual(r["returncode"], 0, "localize_bag failed on %s:\n%s" % (bag, r["log"][-3000:]))
        return r

    def test_1_png_frames_are_the_raw_frames(self):
        import numpy
        import cv2
        import rosbag
        raw, png = {}, {}
        with rosbag.Bag(CONFIG["raw"]) as b:
            for _, m, _ in b.read_messages(topics=["/camera/image_raw"]):
                raw[m.header.stamp.to_nsec()] = numpy.frombuffer(m.data, dtype=numpy.uint8).reshape(m.height, m.step)
        with rosbag.Bag(CONFIG["png"]) as b:
            for _, m, _ in b.read_messages(topics=["/camera/image_raw/compressed"]):
                self.assertIn("png", m.format)
                png[m.header.stamp.to_nsec()] = cv2.imdecode(numpy.frombuffer(m.data, dtype=numpy.uint8),
                                                             cv2.IMREAD_UNCHANGED)
        self.assertGreater(len(raw), 0)
        self.assertEqual(sorted(raw), sorted(png), "the PNG bag's image stamps are not the raw bag's")
        differing = [s for s in raw if not numpy.array_equal(raw[s], png[s])]
        self.assertFalse(differing, "%d of %d PNG frames differ from the raw frames (rendered by another simulate?)"
                         % (len(differing), len(raw)))

    def test_2_png_gives_the_raw_fixes_exactly(self):
        raw = self.check_ran("raw", CONFIG["raw"])
        png = self.check_ran("png", CONFIG["png"])
        stamps = image_stamps(CONFIG["raw"], "/camera/image_raw")
        for name, r in (("raw", raw), ("png", png)):
            self.assertEqual(sorted(r["detections"]), sorted(stamps), "%s: not one NodeDetection per image" % name)
            self.assertTrue(all(len(d) == 1 for d in r["detections"].values()), "%s: repeated NodeDetections" % name)
        for s in stamps:
            a, b = raw["detections"][s][0], png["detections"][s][0]
            self.assertEqual((a.has_node, a.node_id, a.identified_by, a.oriented_by, a.reason),
                             (b.has_node, b.node_id, b.identified_by, b.oriented_by, b.reason),
                             "frame %d: PNG detection differs from raw" % s)
        self.assertGreater(len(raw["poses"]), 0, "the raw bag gives no fix: nothing to compare")
        self.assertEqual(sorted(raw["poses"]), sorted(png["poses"]), "PNG fixes at other frames than raw")
        worst = 0.0
        for s, a in raw["poses"].items():
            p, q = a.pose.pose, png["poses"][s].pose.pose
            worst = max(worst, max(abs(x - y) for x, y in zip(
                (p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z,
                 p.orientation.w),
                (q.position.x, q.position.y, q.position.z, q.orientation.x, q.orientation.y, q.orientation.z,
                 q.orientation.w))))
        print("png: %d fixes, the raw bag's %d; largest difference %.3g" % (len(png["poses"]), len(raw["poses"]), worst))
        self.assertLessEqual(worst, 1e-9, "PNG poses differ from raw by up to %g" % worst)

    def test_3_jpeg_keeps_the_fixes_and_none_is_wrong(self):
        raw = self.check_ran("raw", CONFIG["raw"])
        jpeg = self.check_ran("jpeg", CONFIG["jpeg"])
        stamps = image_stamps(CONFIG["jpeg"], "/camera/image_raw/compressed")
        self.assertEqual(sorted(jpeg["detections"]), sorted(stamps), "jpeg: not one NodeDetection per image")
        kept = len(set(raw["poses"]) & set(jpeg["poses"]))
        fraction = kept / float(len(raw["poses"])) if raw["poses"] else 0.0
        wrong = []
        for s, p in jpeg["poses"].items():
            self.assertIn(s, jpeg["truth"], "no /ground_truth/pose at the fix stamp %d" % s)
            t = jpeg["truth"][s].pose
            e = math.hypot(p.pose.pose.position.x - t.position.x, p.pose.pose.position.y - t.position.y)
            h = abs(math.degrees(math.atan2(math.sin(yaw_of(p.pose.pose.orientation) - yaw_of(t.orientation)),
                                            math.cos(yaw_of(p.pose.pose.orientation) - yaw_of(t.orientation)))))
            if e > CONFIG["wrong_position_m"] or h > CONFIG["wrong_heading_deg"]:
                wrong.append("%.3f s: %.3f m, %.1f deg" % (s * 1e-9, e, h))
        print("jpeg: %d fixes, %d of the raw bag's %d kept (%.1f %%), %d wrong" % (
            len(jpeg["poses"]), kept, len(raw["poses"]), 100 * fraction, len(wrong)))
        self.assertGreaterEqual(fraction, CONFIG["min_jpeg_fraction"], "JPEG kept %d of %d raw fixes" % (
            kept, len(raw["poses"])))
        self.assertFalse(wrong, "wrong JPEG fixes: " + "; ".join(wrong[:10]))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--raw", required=True)
    parser.add_argument("--png", required=True)
    parser.add_argument("--jpeg", required=True)
    parser.add_argument("--node-map", required=True)
    parser.add_argument("--localize-bag", required=True)
    parser.add_argument("--params")
    parser.add_argument("--min-jpeg-fraction", type=float, default=0.95)
    parser.add_argument("--wrong-position-m", type=float, default=0.15)
    parser.add_argument("--wrong-heading-deg", type=float, default=10.0)
    parser.add_argument("--time-budget-ms", type=float, default=1000.0)
    args, rest = parser.parse_known_args()
    workdir = tempfile.mkdtemp(prefix="compressed_bag_test_")
    import yaml
    params = {}
    if args.params:
        with open(args.params) as f:
            params = yaml.safe_load(f) or {}
    params.setdefault("code_reader", {})["time_budget_ms"] = args.time_budget_ms
    params_file = os.path.join(workdir, "params.yaml")
    with open(params_file, "w") as f:
        yaml.safe_dump(params, f)
    CONFIG.update(raw=args.raw, png=args.png, jpeg=args.jpeg, node_map=args.node_map, localize_bag=args.localize_bag,
                  params_file=params_file, min_jpeg_fraction=args.min_jpeg_fraction,
                  wrong_position_m=args.wrong_position_m, wrong_heading_deg=args.wrong_heading_deg, workdir=workdir)
    try:
        import rosunit
        rosunit.unitrun("ground_node_localization", "compressed_bag_standalone", CompressedBag,
                        sysargs=[sys.argv[0]] + rest)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
