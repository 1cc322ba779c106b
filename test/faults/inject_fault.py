#!/usr/bin/env python3
"""Writes a faulted copy of a simulated walk and a sidecar that says what the fault is.

    inject_fault.py --case NAME --in BASE.bag --out DIR/NAME.bag

writes DIR/NAME.bag, DIR/NAME_fault.yaml (the fault: kind, start/end bag time, what the
keep-out contract requires in which window; read by test_keep_out_contract.py) and copies
BASE_nodes.yaml / BASE_truth.csv (/ BASE_planted.csv) beside it as NAME_*, so that a case is
found by its name alone (fault.test: dir:=DIR case:=NAME).

Cases whose fault is an action of the judge (initialpose, reconfigure, kill the manager, play the
bag twice) or is in the simulated bag itself (planted stickers) leave the bag unchanged: NAME.bag
is then a symbolic link to BASE.bag (a copy would cost 0.8 GB and a minute of build).

Fault times are seconds from the start of the bag (CASES below); the sidecar gives them as
absolute bag time (the stamps the judge compares with), with the relative figures beside them.
Runs with Debian's /usr/bin/python3 (rosbag); Python 3.8 features only.
"""
import argparse
import os
import shutil
import sys

import rosbag
import rospy
import yaml
from sensor_msgs.msg import CameraInfo, Image

ODOMETRY_TOPICS = ("/tf", "/vo/odom")
CAMERA_TOPICS = ("/camera/image_raw", "/camera/camera_info")

# Each case: what changes in the bag (kind) and when (seconds from the bag start). `empty_rule`
# is what the contract requires inside the window (interface.md, "The keep-out contract", rule 4):
#   odometry_silent     the judge derives from the bag when the newest odometry is older than
#                       odometry_timeout; the zone must be empty then unless a fix bounds it;
#   until_decoded_fix   from the step until the first decoded fix after it, every zone is empty;
#   none                no emptiness is required (the fault must not delay or falsify anything).
# `decodable_after`: nodes can still be decoded after the fault, so fixes must come back.
CASES = {
    "baseline": dict(kind="none", description="the unfaulted walk"),
    "odom_freeze": dict(kind="odometry_freeze", start_s=12.0, end_s=22.0, empty_rule="odometry_silent",
                        description="odom -> vest on /tf and /vo/odom stop for 10 s"),
    # The binned 640 x 512 camera, whose codes never decode (walk_binned): after the silence only the
    # code matcher can name a node and restart the estimate.
    "odom_freeze_binned": dict(kind="odometry_freeze", start_s=7.0, end_s=11.0, empty_rule="odometry_silent",
                               description="odom -> vest stop for 4 s, binned camera whose codes never decode"),
    "odom_jump": dict(kind="odometry_jump", start_s=21.2, jump_m=5.0, empty_rule="until_decoded_fix",
                      description="odom -> vest offset by 5 m (x of odom) from 21.2 s on, one step"),
    "odom_reset": dict(kind="odometry_reset", start_s=29.8, empty_rule="until_decoded_fix",
                       description="odom -> vest restarts at identity at 29.8 s (pose relative to the reset point)"),
    "odom_lag": dict(kind="odometry_lag", start_s=12.0, end_s=22.0, lag_s=0.5, empty_rule="odometry_silent",
                     description="odometry recorded 0.5 s late for 10 s (header stamps unchanged)"),
    "camera_stop": dict(kind="camera_stop", start_s=20.0, end_s=50.0, empty_rule="none",
                        description="no image and no camera_info for 30 s"),
    "camera_clock": dict(kind="camera_clock", start_s=12.0, end_s=18.0, ahead_s=2.0, glitch_s=24.0,
                         glitch_ahead_s=60.0, empty_rule="none",
                         description="image and camera_info stamps 2 s ahead for 6 s, then one frame 60 s ahead"),
    "tf_static_late": dict(kind="tf_static_late", start_s=0.0, end_s=5.0, empty_rule="none",
                           description="the latched mount on /tf_static appears only at 5 s"),
    "bag_loop": dict(kind="bag_loop", laps=2, empty_rule="until_decoded_fix",
                     description="the bag played twice (rosbag play -l): time jumps back to the start"),
    "manager_respawn": dict(kind="manager_respawn", start_s=15.0, empty_rule="none",
                            description="kill -9 of the nodelet manager at 15 s (respawn:=true)"),
    "malformed_frames": dict(kind="malformed_frames", start_s=10.0, end_s=30.0, every_frames=3, empty_rule="none",
                             description="mono16 with odd step, short buffer, 0 x N, 20000 x 20000 with 16 bytes, "
                                         "bayer_rggb8, 32FC1 between good frames; debug_image subscribed"),
    "bad_camera_info": dict(kind="bad_camera_info", start_s=14.0, end_s=20.0, empty_rule="none",
                            description="camera_info K identity for 3 s, then fx 1e6 for 3 s"),
    "bad_initialpose": dict(kind="bad_initialpose", start_s=12.0, end_s=18.5, nan_at_s=12.0, not_pd_at_s=18.0,
                            offset_m=1.5, empty_rule="none",
                            description="initialpose with NaN x at 12 s, with a covariance that is not positive "
                                        "definite (1.5 m off the truth) at 18 s"),
    "refused_reconfigure": dict(kind="refused_reconfigure", start_s=12.0, end_s=12.5, empty_rule="none",
                                node="node_detector",
                                values={"min_node_distance_m": 5.0, "max_node_distance_m": 2.0},
                                description="node_detector min_node_distance_m 5 > max_node_distance_m 2 (each "
                                            "in its .cfg range; validate() refuses)"),
    "planted_offset": dict(kind="planted_offset", empty_rule="none",
                           description="two planted stickers print the ids of the nodes 2.4 m from them "
                                       "(a consistent wrong relocation)"),
    "planted_start": dict(kind="planted_start", empty_rule="none",
                          description="the node the walk starts over prints another node's id"),
}


def sec(t):
    return t.to_sec() if hasattr(t, "to_sec") else float(t)


def quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def quat_conj(q):
    return (-q[0], -q[1], -q[2], q[3])


def quat_rotate(q, v):
    p = quat_mul(quat_mul(q, (v[0], v[1], v[2], 0.0)), quat_conj(q))
    return p[:3]


class Rigid(object):
    """A rigid transform (translation, quaternion x y z w)."""

    def __init__(self, t, q):
        self.t, self.q = tuple(t), tuple(q)

    def inverse(self):
        qi = quat_conj(self.q)
        ti = quat_rotate(qi, self.t)
        return Rigid((-ti[0], -ti[1], -ti[2]), qi)

    def __mul__(self, other):
        r = quat_rotate(self.q, other.t)
        return Rigid((self.t[0] + r[0], self.t[1] + r[1], self.t[2] + r[2]), quat_mul(self.q, other.q))


def rigid_of_transform(tr):
    return Rigid((tr.translation.x, tr.translation.y, tr.translation.z),
                 (tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w))


def rigid_of_pose(p):
    return Rigid((p.position.x, p.position.y, p.position.z),
                 (p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w))


def set_transform(tr, r):
    tr.translation.x, tr.translation.y, tr.translation.z = r.t
    tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w = r.q


def set_pose(p, r):
    p.position.x, p.position.y, p.position.z = r.t
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = r.q


def is_odometry_tf(msg):
    return any(t.header.frame_id.lstrip("/") == "odom" for t in msg.transforms)


def connection_header(header):
    """rosbag hands the header as bytes; write() wants str."""
    return {k: (v.decode() if isinstance(v, bytes) else v) for k, v in header.items()}


def deserialize(raw):
    msg = raw[4]()
    msg.deserialize(raw[1])
    return msg


def malformed_image(kind, template):
    """One broken frame of `kind`, with the good frame's header."""
    img = Image()
    img.header = template.header
    img.is_bigendian = 0
    w, h = template.width, template.height
    if kind == "mono16_odd_step":
        img.width, img.height, img.encoding, img.step = w, h, "mono16", 2 * w + 1
        img.data = bytes(img.step * h)
    elif kind == "short_buffer":
        img.width, img.height, img.encoding, img.step = w, h, "mono8", w
        img.data = bytes(w * h // 2)
    elif kind == "zero_width":
        img.width, img.height, img.encoding, img.step = 0, h, "mono8", 0
        img.data = b""
    elif kind == "huge_header":
        img.width, img.height, img.encoding, img.step = 20000, 20000, "mono8", 20000
        img.data = bytes(16)
    elif kind == "bayer_rggb8":
        img.width, img.height, img.encoding, img.step = w, h, "bayer_rggb8", w
        img.data = bytes(template.data)
    elif kind == "float32":
        img.width, img.height, img.encoding, img.step = w, h, "32FC1", 4 * w
        img.data = bytes(4 * w * h)
    else:
        raise ValueError(kind)
    return img


MALFORMED_KINDS = ("mono16_odd_step", "short_buffer", "zero_width", "huge_header", "bayer_rggb8", "float32")


def copy_beside(src_base, dst_base, suffix):
    src = src_base + suffix
    if os.path.exists(src):
        shutil.copyfile(src, dst_base + suffix)
        return True
    return False


def csv_pairs(path):
    """The first two integer columns of each row of a CSV with a header line (none if no file)."""
    rows = []
    if os.path.exists(path):
        with open(path) as f:
            next(f)
            for line in f:
                parts = line.strip().split(",")
                if len(parts) >= 2:
                    rows.append((int(parts[0]), int(parts[1])))
    return rows


def truth_rows(path):
    """(stamp in seconds, node id) per frame and node wholly in view."""
    return [(stamp_ns * 1e-9, node) for stamp_ns, node in csv_pairs(path)]


def planted_ids(path):
    """(true id, shown id) per planted sticker."""
    return csv_pairs(path)


def write_faulted(spec, in_path, out_path, t0):
    """Copies in_path to out_path with the fault of `spec`; returns extra sidecar fields."""
    kind = spec["kind"]
    extra = {}
    start = t0 + spec.get("start_s", 0.0)
    end = t0 + spec.get("end_s", spec.get("start_s", 0.0))
    pending = []  # (time, topic, raw, header) delayed messages (odometry lag), in time order
    reset_origin = None  # odom -> vest at the reset (odometry_reset)
    frame_index = 0
    malformed_count = {}
    broken = []  # (record time, image, image connection header) of the broken frame to write next
    with rosbag.Bag(in_path) as src, rosbag.Bag(out_path, "w") as dst:
        def put(topic, raw, t, header):
            dst.write(topic, raw, t, raw=True, connection_header=connection_header(header))

        def put_msg(topic, msg, t, header):
            dst.write(topic, msg, t, connection_header=connection_header(header))

        def flush(until):
            while pending and pending[0][0] <= until:
                t, topic, raw, header = pending.pop(0)
                put(topic, raw, rospy.Time.from_sec(t), header)

        for topic, raw, t, header in src.read_messages(raw=True, return_connection_header=True):
            ts = t.to_sec()
            flush(ts)
            odometry = topic == "/vo/odom" or (topic == "/tf" and is_odometry_tf(deserialize(raw)))
            if kind == "odometry_freeze" and odometry and start <= ts < end:
                continue
            if kind == "odometry_lag" and odometry and start <= ts < end:
                pending.append((ts + spec["lag_s"], topic, raw, header))
                continue
            if kind in ("odometry_jump", "odometry_reset") and odometry and ts >= start:
                msg = deserialize(raw)
                if topic == "/tf":
                    for tr in msg.transforms:
                        if tr.header.frame_id.lstrip("/") != "odom":
                            continue
                        r = rigid_of_transform(tr.transform)
                        if kind == "odometry_jump":
                            r = Rigid((r.t[0] + spec["jump_m"], r.t[1], r.t[2]), r.q)
                        else:
                            if reset_origin is None:
                                reset_origin = r
                                extra["reset_at"] = tr.header.stamp.to_sec()
                            r = reset_origin.inverse() * r
                        set_transform(tr.transform, r)
                else:
                    # /vo/odom carries the same pose; the reset origin is the /tf one at the same
                    # stamp (the simulator writes /tf first).
                    r = rigid_of_pose(msg.pose.pose)
                    if kind == "odometry_jump":
                        r = Rigid((r.t[0] + spec["jump_m"], r.t[1], r.t[2]), r.q)
                    else:
                        if reset_origin is None:
                            reset_origin = r
                        r = reset_origin.inverse() * r
                    set_pose(msg.pose.pose, r)
                put_msg(topic, msg, t, header)
                continue
            if kind == "camera_stop" and topic in CAMERA_TOPICS and start <= ts < end:
                continue
            if kind == "camera_clock" and topic in CAMERA_TOPICS:
                glitch = t0 + spec["glitch_s"]
                msg = deserialize(raw)
                stamp = msg.header.stamp.to_sec()
                if start <= ts < end:
                    msg.header.stamp = rospy.Time.from_sec(stamp + spec["ahead_s"])
                elif ts >= glitch and ("glitch_record" not in extra or extra["glitch_record"] == ts):
                    # one frame (its image and its camera_info) far ahead
                    msg.header.stamp = rospy.Time.from_sec(stamp + spec["glitch_ahead_s"])
                    extra["glitch_record"] = ts
                    extra["glitch_stamp"] = msg.header.stamp.to_sec()
                put_msg(topic, msg, t, header)
                continue
            if kind == "tf_static_late" and topic == "/tf_static":
                put(topic, raw, rospy.Time.from_sec(end), header)  # header stamp unchanged
                continue
            if kind == "bad_camera_info" and topic == "/camera/camera_info" and start <= ts < end:
                msg = deserialize(raw)
                if ts < 0.5 * (start + end):
                    msg.K = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
                    msg.P = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]
                else:
                    k = list(msg.K)
                    p = list(msg.P)
                    k[0] = p[0] = 1e6
                    msg.K, msg.P = k, p
                put_msg(topic, msg, t, header)
                continue
            if kind == "malformed_frames" and topic == "/camera/image_raw":
                put(topic, raw, t, header)
                if start <= ts < end and frame_index % spec["every_frames"] == 0:
                    good = deserialize(raw)
                    bad_kind = MALFORMED_KINDS[(frame_index // spec["every_frames"]) % len(MALFORMED_KINDS)]
                    bad = malformed_image(bad_kind, good)
                    # Between this frame and the next (15 Hz): 1/30 s later, stamp and record time.
                    bad.header.stamp = rospy.Time.from_sec(good.header.stamp.to_sec() + 1.0 / 30)
                    broken.append((rospy.Time.from_sec(ts + 1.0 / 30), bad, header))
                    malformed_count[bad_kind] = malformed_count.get(bad_kind, 0) + 1
                if start <= ts < end:
                    frame_index += 1
                continue
            if kind == "malformed_frames" and topic == "/camera/camera_info":
                put(topic, raw, t, header)
                # With the broken frame its own camera_info (a camera subscriber pairs image and
                # camera_info by stamp: without one the broken frame would never reach the detector).
                while broken:
                    bad_t, bad, image_header = broken.pop(0)
                    info = deserialize(raw)
                    info.header.stamp = bad.header.stamp
                    put_msg("/camera/image_raw", bad, bad_t, image_header)
                    put_msg("/camera/camera_info", info, bad_t, header)
                continue
            put(topic, raw, t, header)
        flush(float("inf"))
    extra.pop("glitch_record", None)
    if malformed_count:
        extra["malformed_frames"] = malformed_count
    return extra


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--case", required=True, choices=sorted(CASES))
    parser.add_argument("--in", dest="in_path", required=True, help="the base bag (a simulate output)")
    parser.add_argument("--out", required=True, help="DIR/NAME.bag")
    args = parser.parse_args()
    spec = dict(CASES[args.case])
    if not args.out.endswith(".bag") or not args.in_path.endswith(".bag"):
        sys.exit("inject_fault.py: --in and --out must name .bag files")
    in_base, out_base = args.in_path[:-4], args.out[:-4]
    with rosbag.Bag(args.in_path) as bag:
        t0, t1 = bag.get_start_time(), bag.get_end_time()
    tmp = args.out + ".part"
    extra = {}
    if os.path.lexists(args.out):
        os.remove(args.out)
    if spec["kind"] in ("odometry_freeze", "odometry_jump", "odometry_reset", "odometry_lag", "camera_stop",
                        "camera_clock", "tf_static_late", "malformed_frames", "bad_camera_info"):
        extra = write_faulted(spec, args.in_path, tmp, t0)
        os.replace(tmp, args.out)
    else:
        os.symlink(os.path.abspath(args.in_path), args.out)
    for suffix in ("_nodes.yaml", "_truth.csv", "_planted.csv"):
        copy_beside(in_base, out_base, suffix)

    fault = {"kind": spec["kind"], "description": spec["description"], "empty_rule": spec.get("empty_rule", "none"),
             "decodable_after": True, "lap": 0}
    for key in ("start_s", "end_s"):
        if key in spec:
            fault[key[:-2]] = t0 + spec[key]
            fault[key] = spec[key]
    if spec["kind"] in ("odometry_jump", "odometry_reset", "manager_respawn"):
        fault["end"], fault["end_s"] = fault["start"], fault["start_s"]  # a step: the fault ends where it starts
    for key in ("jump_m", "lag_s", "ahead_s", "glitch_ahead_s", "offset_m", "node", "values", "laps"):
        if key in spec:
            fault[key] = spec[key]
    if "glitch_s" in spec:
        fault["glitch_s"] = spec["glitch_s"]
    fault.update(extra)
    if spec["kind"] == "bag_loop":
        # The step is the rewind to the start of the bag at the beginning of the second lap.
        fault.update(start=t0, end=t0, start_s=0.0, end_s=0.0, lap=1)
    if spec["kind"] == "bad_initialpose":
        fault["initialposes"] = [{"at": t0 + spec["nan_at_s"], "what": "nan"},
                                 {"at": t0 + spec["not_pd_at_s"], "what": "not_positive_definite",
                                  "offset_m": spec["offset_m"]}]
    if spec["kind"] in ("planted_offset", "planted_start"):
        # The window: from the first whole view of a planted sticker to 2 s after its last one.
        planted = planted_ids(in_base + "_planted.csv")
        ids = set(p[0] for p in planted)
        seen = [s for s, n in truth_rows(in_base + "_truth.csv") if n in ids]
        if not seen:
            sys.exit("inject_fault.py: %s: no planted sticker in %s_planted.csv is seen" % (args.case, in_base))
        fault.update(start=min(seen), end=max(seen) + 2.0, start_s=min(seen) - t0, end_s=max(seen) + 2.0 - t0,
                     planted=[{"true_id": a, "shown_id": b} for a, b in planted])
    sidecar = {
        "case": args.case,
        "bag": os.path.basename(args.out),
        "base_bag": os.path.abspath(args.in_path),
        "bag_start": t0,
        "bag_end": t1,
        "laps": spec.get("laps", 1),
        "start_known": False,  # neither initialpose (a valid one) nor start_node is given
        "debug_image": spec["kind"] == "malformed_frames",
        "faults": [] if spec["kind"] == "none" else [fault],
    }
    with open(out_base + "_fault.yaml", "w") as f:
        f.write("# written by inject_fault.py --case %s; times are bag time (s), *_s from the bag start\n" % args.case)
        yaml.safe_dump(sidecar, f, default_flow_style=False, sort_keys=False)
    print("inject_fault.py: %s -> %s (%s)" % (args.case, args.out, spec["description"]))


if __name__ == "__main__":
    main()
