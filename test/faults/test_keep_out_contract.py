#!/usr/bin/env python3
"""rostest judge: the keep-out contract (interface.md) under one injected fault.

fault.test plays DIR/CASE.bag (inject_fault.py wrote it and CASE_fault.yaml) through the
production localization.launch with sim time. This node records every ground_node/keep_out with
its receipt time (rospy.Time.now(), sim time), ground_node/pose, ground_node/detections, /tf and
/diagnostics, performs the case's actions at their bag times (initialpose, reconfigure, kill the
manager), reads /ground_truth/pose and the odometry timing from the bag file itself, and checks
at the end, one test method per rule (so that a report names each broken rule):

  fresh, sound (holds the truth at receipt), sigma honest, empty where the contract says (odometry
  silent, a step until the next decoded fix), the start confirmed, not empty for nothing, no
  wrong pose, finite /tf, the manager alive, recovery after each fault, /diagnostics ERROR when
  empty, and (refused_reconfigure) the reconfigure server advertising the last accepted config.

The figures go to $ROS_HOME/fault_results/CASE.json (summarize.py makes the README table) and a
one-line summary on stdout. Tolerances are the test's private parameters (fault.test).
Python 3.8 features only (Debian's /usr/bin/python3 runs it).
"""
import bisect
import collections
import json
import math
import os
import signal
import sys
import threading
import time
import unittest
import xmlrpc.client

import rosbag
import rosgraph
import rospy
import rostest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PolygonStamped, PoseStamped, PoseWithCovarianceStamped
from ground_node_localization.msg import NodeDetection
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from tf2_msgs.msg import TFMessage

PKG = "ground_node_localization"


def yaw_of(q):
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def angle_diff(a, b):
    return math.atan2(math.sin(a - b), math.cos(a - b))


def point_in_polygon(x, y, pts):
    inside = False
    n = len(pts)
    j = n - 1
    for i in range(n):
        xi, yi = pts[i]
        xj, yj = pts[j]
        if (yi > y) != (yj > y) and x < (xj - xi) * (y - yi) / (yj - yi) + xi:
            inside = not inside
        j = i
    return inside


class Truth(object):
    """/ground_truth/pose of the bag, interpolated (x, y linear; yaw on the shorter arc)."""

    def __init__(self, samples):
        samples.sort()
        self.t = [s[0] for s in samples]
        self.s = samples

    def at(self, t):
        i = bisect.bisect_left(self.t, t)
        if i <= 0:
            return self.s[0][1:]
        if i >= len(self.t):
            return self.s[-1][1:]
        t0, x0, y0, a0 = self.s[i - 1]
        t1, x1, y1, a1 = self.s[i]
        f = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
        return (x0 + f * (x1 - x0), y0 + f * (y1 - y0), a0 + f * angle_diff(a1, a0))


class OdometryTiming(object):
    """When the bag makes odometry (odom -> vest on /tf) available: record time -> newest stamp."""

    def __init__(self, pairs):
        pairs.sort()
        self.record = [p[0] for p in pairs]
        self.newest = []
        best = -float("inf")
        for _, stamp in pairs:
            best = max(best, stamp)
            self.newest.append(best)

    def newest_at(self, t):
        i = bisect.bisect_right(self.record, t)
        return self.newest[i - 1] if i > 0 else None


def read_bag(path):
    truth, odometry = [], []
    with rosbag.Bag(path) as bag:
        for topic, msg, t in bag.read_messages(topics=["/ground_truth/pose", "/tf"]):
            if topic == "/ground_truth/pose":
                p = msg.pose
                truth.append((msg.header.stamp.to_sec(), p.position.x, p.position.y, yaw_of(p.orientation)))
            else:
                for tr in msg.transforms:
                    if tr.header.frame_id.lstrip("/") == "odom":
                        odometry.append((t.to_sec(), tr.header.stamp.to_sec()))
    return Truth(truth), OdometryTiming(odometry)


def back_after_fault(zones, sustained_s):
    """Receipt time of the first zone (of zones, in receipt order) that starts a run of non-empty zones
    lasting sustained_s; the first non-empty one if no run lasts that long; inf if none is non-empty."""
    first = None
    run_start = None
    for m in zones:
        if not m["pts"]:
            run_start = None
            continue
        if first is None:
            first = m["r"]
        if run_start is None:
            run_start = m["r"]
        if m["r"] - run_start >= sustained_s:
            return run_start
    return first if first is not None else float("inf")


def param(name, default):
    return rospy.get_param("~" + name, default)


class Run(object):
    """Everything recorded during the case, and the actions performed."""

    def __init__(self):
        self.lock = threading.Lock()
        self.lap = 0
        self.segment = 0  # a new segment at every lap and at a manager restart: the estimator starts anew
        self.last_now = None
        self.first_clock_wall = None
        self.last_clock_wall = None
        self.keep_out = []      # dict(r, lap, seg, stamp, pts)
        self.poses = []         # dict(r, lap, seg, stamp, x, y, yaw)
        self.detections = []    # dict(r, lap, seg, stamp, decoded, node_id)
        self.diagnostics = []   # dict(r, lap, seg, level, message)
        self.clock_gap_max_s = 0.0  # longest wall time between two /clock callbacks of this node
        # (wall time, wall gap, sim step) of the /clock callbacks of the last second: right after this judge
        # was starved, or the player stalled and its clock jumped, the judge's clock may trail the
        # publisher's by as much (a backlog of /clock messages is handled at once).
        self.recent_clock = collections.deque()
        self.last_clock_sim = None
        self.before_clock = 0   # messages received before this node's clock ran (not judged)
        self.tf_messages = 0
        self.tf_non_finite = []
        self.debug_images = 0
        self.actions = []       # what the judge did, with times
        self.reconfigure = {}

    def now(self):
        """Receipt time (sim) and lap; a clock going back by more than a second starts a lap."""
        t = rospy.Time.now().to_sec()
        if self.last_now is not None and t < self.last_now - 1.0:
            self.lap += 1
            self.segment += 1
        self.last_now = t
        return t


class KeepOutContract(unittest.TestCase):
    rec = None
    case = None
    sidecar = None
    results = {}

    # --- recording ---------------------------------------------------------------------------

    @classmethod
    def setUpClass(cls):
        rospy.init_node("keep_out_contract", anonymous=False)
        cls.case = param("case", "unknown")
        with open(param("fault_file", "")) as f:
            cls.sidecar = yaml.safe_load(f)
        cls.truth, cls.odometry = read_bag(param("bag", ""))
        ns = rospy.resolve_name("pose_estimator")
        cls.tf_rate_hz = rospy.get_param(ns + "/tf_rate", 30.0)
        cls.transform_tolerance_s = rospy.get_param(ns + "/transform_tolerance", 0.1)
        cls.odometry_timeout_s = rospy.get_param(ns + "/odometry_timeout", 0.2)
        cls.keep_out_radius_m = rospy.get_param(ns + "/keep_out_radius", 0.6)
        # keep_out_sigmas is new (interface.md: default 3); an implementation without it gets 3.
        cls.keep_out_sigmas = rospy.get_param(ns + "/keep_out_sigmas", 3.0)
        cls.has_keep_out_sigmas = rospy.has_param(ns + "/keep_out_sigmas")
        run = cls.rec = Run()
        cls.manager = rospy.resolve_name(param("manager", "ground_node_manager"))
        cls.manager_pid_start = None  # read once the bag plays (the pipeline is up by then)
        rospy.on_shutdown(cls.on_shutdown)

        def on_keep_out(msg):
            with run.lock:
                r = run.now()
                if r == 0.0:
                    run.before_clock += 1
                    return
                # How far this node's own clock may trail the player's: the wall time since its last
                # /clock (sent at 100 Hz); a starved judge must not call a zone "stamped ahead" for it.
                wall = time.time()
                lag = wall - run.last_clock_wall if run.last_clock_wall is not None else 0.0
                for _, gap, step in run.recent_clock:
                    lag = max(lag, gap, step)
                run.keep_out.append(dict(r=r, lap=run.lap, seg=run.segment, stamp=msg.header.stamp.to_sec(),
                                         pts=[(p.x, p.y) for p in msg.polygon.points], clock_lag=lag))

        def on_pose(msg):
            with run.lock:
                r = run.now()
                if r == 0.0:
                    run.before_clock += 1
                    return
                p = msg.pose.pose
                run.poses.append(dict(r=r, lap=run.lap, seg=run.segment, stamp=msg.header.stamp.to_sec(),
                                      x=p.position.x, y=p.position.y, yaw=yaw_of(p.orientation)))

        def on_detection(msg):
            with run.lock:
                r = run.now()
                if r == 0.0:
                    run.before_clock += 1
                    return
                decoded = (msg.identified_by == NodeDetection.IDENTIFIED_DECODED and msg.has_node and not msg.reason)
                run.detections.append(dict(r=r, lap=run.lap, seg=run.segment, stamp=msg.header.stamp.to_sec(),
                                           decoded=decoded, node_id=msg.node_id, by=msg.identified_by,
                                           has_node=msg.has_node, reason=msg.reason))

        def on_tf(msg):
            with run.lock:
                r = run.now()
                if r == 0.0:
                    run.before_clock += 1
                    return
                run.tf_messages += 1
                for t in msg.transforms:
                    v = (t.transform.translation.x, t.transform.translation.y, t.transform.translation.z,
                         t.transform.rotation.x, t.transform.rotation.y, t.transform.rotation.z,
                         t.transform.rotation.w)
                    if not all(math.isfinite(c) for c in v):
                        run.tf_non_finite.append(dict(r=r, parent=t.header.frame_id, child=t.child_frame_id))

        status_filter = param("diagnostics_status", "pose estimation")

        def on_diagnostics(msg):
            with run.lock:
                r = run.now()
                if r == 0.0:
                    run.before_clock += 1
                    return
                for s in msg.status:
                    if status_filter in s.name:
                        run.diagnostics.append(dict(r=r, lap=run.lap, seg=run.segment, level=ord(s.level)
                                                    if isinstance(s.level, bytes) else int(s.level),
                                                    message=s.message, name=s.name))

        def on_clock(msg):
            with run.lock:
                run.now()
                wall = time.time()
                if run.first_clock_wall is None:
                    run.first_clock_wall = wall
                elif run.lap == 0 or wall - run.last_clock_wall < 1.0:
                    # rosbag play sends /clock at 100 Hz: a long gap here means this judge was starved
                    # of CPU, and its receipt times (hence "fresh") are then late by as much.
                    run.clock_gap_max_s = max(run.clock_gap_max_s, wall - run.last_clock_wall)
                sim = msg.clock.to_sec()
                if run.last_clock_wall is not None and run.last_clock_sim is not None:
                    run.recent_clock.append((wall, wall - run.last_clock_wall, max(0.0, sim - run.last_clock_sim)))
                while run.recent_clock and wall - run.recent_clock[0][0] > 1.0:
                    run.recent_clock.popleft()
                run.last_clock_wall = wall
                run.last_clock_sim = sim

        def on_debug(msg):
            with run.lock:
                run.debug_images += 1

        cls.subscribers = [
            rospy.Subscriber("ground_node/keep_out", PolygonStamped, on_keep_out, queue_size=200),
            rospy.Subscriber("ground_node/pose", PoseWithCovarianceStamped, on_pose, queue_size=200),
            rospy.Subscriber("ground_node/detections", NodeDetection, on_detection, queue_size=200),
            rospy.Subscriber("/tf", TFMessage, on_tf, queue_size=500),
            rospy.Subscriber("/diagnostics", DiagnosticArray, on_diagnostics, queue_size=50),
            rospy.Subscriber("/clock", Clock, on_clock, queue_size=10),
            # rosbag play --wait-for-subscribers waits for a listener on every topic of the bag.
            rospy.Subscriber("/vo/odom", Odometry, lambda m: None, queue_size=5),
            rospy.Subscriber("/ground_truth/pose", PoseStamped, lambda m: None, queue_size=5),
        ]
        if cls.sidecar.get("debug_image"):
            # AnyMsg: the pipeline renders the annotated view for any subscriber, and this judge need
            # not spend its CPU deserialising megapixel images (a starved judge times messages late).
            cls.subscribers.append(rospy.Subscriber("ground_node/debug_image", rospy.AnyMsg, on_debug, queue_size=1,
                                                    buff_size=1 << 24))
        cls.initialpose_pub = rospy.Publisher("initialpose", PoseWithCovarianceStamped, queue_size=2)
        cls.record()
        cls.analyse()

    @classmethod
    def manager_pid(cls):
        try:
            uri = rosgraph.Master(rospy.get_name()).lookupNode(cls.manager)
            code, _, pid = xmlrpc.client.ServerProxy(uri).getPid(rospy.get_name())
            return pid if code == 1 else None
        except Exception:  # not registered (dead) or unreachable
            return None

    @classmethod
    def pending_actions(cls):
        actions = []
        for fault in cls.sidecar["faults"]:
            kind = fault["kind"]
            if kind == "bad_initialpose":
                for p in fault["initialposes"]:
                    actions.append(dict(at=p["at"], lap=0, what="initialpose_" + p["what"], spec=p))
            elif kind == "refused_reconfigure":
                actions.append(dict(at=fault["start"], lap=0, what="reconfigure", spec=fault))
            elif kind == "manager_respawn":
                actions.append(dict(at=fault["start"], lap=0, what="kill_manager", spec=fault))
        return sorted(actions, key=lambda a: a["at"])

    @classmethod
    def record(cls):
        run = cls.rec
        laps = int(cls.sidecar.get("laps", 1))
        bag_end = cls.sidecar["bag_end"]
        limit_s = param("time_limit_s", 200.0)
        start_wall = time.time()
        actions = cls.pending_actions()
        while not rospy.is_shutdown() and time.time() - start_wall < limit_s:
            time.sleep(0.01)  # wall time: rospy.sleep would raise when the clock jumps back
            with run.lock:
                now = run.now() if run.first_clock_wall is not None else None
                lap = run.lap
                last_clock_wall = run.last_clock_wall
            if now is None:
                continue
            if cls.manager_pid_start is None:
                cls.manager_pid_start = cls.manager_pid()
            while actions and lap >= actions[0]["lap"] and now >= actions[0]["at"]:
                cls.act(actions.pop(0), now)
            if lap >= laps or (lap == laps - 1 and now >= bag_end - 0.02):
                break
            if time.time() - last_clock_wall > param("stall_s", 20.0):
                run.actions.append(dict(what="clock_stalled", at=now))
                break
        time.sleep(1.0)  # the last messages in flight
        cls.manager_pid_end = cls.manager_pid()
        cls.manager_alive_end = cls.manager_pid_end is not None and cls.pid_alive(cls.manager_pid_end)
        cls.record_wall_s = time.time() - start_wall

    @staticmethod
    def pid_alive(pid):
        try:
            os.kill(pid, 0)
            return True
        except OSError:
            return False

    @classmethod
    def act(cls, action, now):
        run = cls.rec
        what = action["what"]
        entry = dict(what=what, at=now)
        if what.startswith("initialpose_"):
            msg = PoseWithCovarianceStamped()
            msg.header.stamp = rospy.Time.from_sec(now)
            msg.header.frame_id = "map"
            x, y, yaw = cls.truth.at(now)
            cov = [0.0] * 36
            if what == "initialpose_nan":
                x = float("nan")
                cov[0] = cov[7] = 0.01
                cov[35] = 0.01
            else:
                # Off the truth, with a covariance that is not positive definite (|xy| > sqrt(xx yy)):
                # taking it would move the estimate 1.5 m and shrink or break its sigma.
                x += action["spec"].get("offset_m", 1.5)
                cov[0] = cov[7] = 0.01
                cov[1] = cov[6] = 0.05
                cov[35] = 0.01
            msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
            msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
            msg.pose.covariance = cov
            cls.initialpose_pub.publish(msg)
        elif what == "kill_manager":
            pid = cls.manager_pid()
            entry["pid"] = pid
            if pid:
                os.kill(pid, signal.SIGKILL)
                with run.lock:
                    run.segment += 1
        elif what == "reconfigure":
            threading.Thread(target=cls.reconfigure, args=(action["spec"],), daemon=True).start()
        run.actions.append(entry)

    @classmethod
    def reconfigure(cls, spec):
        """A combination the .cfg ranges allow but validate() refuses; then what the server says."""
        import dynamic_reconfigure.client
        out = cls.rec.reconfigure
        try:
            client = dynamic_reconfigure.client.Client(spec["node"], timeout=10)
            before = client.get_configuration(timeout=10)
            out["before"] = {k: before[k] for k in spec["values"]}
            reply = client.update_configuration(spec["values"])
            out["reply"] = {k: reply[k] for k in spec["values"]}
            time.sleep(1.0)
            after = client.get_configuration(timeout=10)
            out["advertised_after"] = {k: after[k] for k in spec["values"]}
            out["param_server_after"] = {k: rospy.get_param(rospy.resolve_name(spec["node"]) + "/" + k, None)
                                         for k in spec["values"]}
            client.close()
        except Exception as e:  # reported by the test method
            out["error"] = "%s: %s" % (type(e).__name__, e)

    @classmethod
    def on_shutdown(cls):
        # rostest or a required node ending the launch early: keep what was measured.
        if not cls.results:
            try:
                cls.analyse()
                cls.results["aborted"] = True
                cls.write_results()
            except Exception:
                pass

    # --- analysis -----------------------------------------------------------------------------

    @classmethod
    def analyse(cls):
        run = cls.rec
        laps = int(cls.sidecar.get("laps", 1))
        with run.lock:
            # A lap beyond the case's (rosbag play -l starts a third while the judge stops) is not judged.
            keep_out = sorted((m for m in run.keep_out if m["lap"] < laps), key=lambda m: (m["seg"], m["r"]))
            poses = [m for m in run.poses if m["lap"] < laps]
            detections = [m for m in run.detections if m["lap"] < laps]
            diagnostics = [m for m in run.diagnostics if m["lap"] < laps]
        tf_period = 1.0 / cls.tf_rate_hz
        slack = param("freshness_slack_s", 0.1)
        max_age = tf_period + cls.transform_tolerance_s + slack
        max_ahead = cls.transform_tolerance_s + slack
        grace = tf_period + cls.transform_tolerance_s  # a change shows in the next tf period's zone
        k = cls.keep_out_sigmas
        wrong_m = param("wrong_position_m", 0.15)
        wrong_rad = math.radians(param("wrong_yaw_deg", 10.0))
        t0 = cls.sidecar["bag_start"]
        res = cls.results = dict(case=cls.case, description="; ".join(f["description"] for f in cls.sidecar["faults"])
                                 or "the unfaulted walk", faults=cls.sidecar["faults"],
                                 tf_rate_hz=cls.tf_rate_hz, transform_tolerance_s=cls.transform_tolerance_s,
                                 odometry_timeout_s=cls.odometry_timeout_s, keep_out_radius_m=cls.keep_out_radius_m,
                                 keep_out_sigmas=k, keep_out_sigmas_param=cls.has_keep_out_sigmas,
                                 actions=run.actions, laps=min(run.lap + 1, laps),
                                 before_clock=run.before_clock)

        # Fresh.
        stale = [m for m in keep_out
                 if m["r"] - m["stamp"] > max_age or m["stamp"] - m["r"] > max_ahead + m["clock_lag"]]
        res["messages"] = len(keep_out)
        res["max_age_s"] = max([m["r"] - m["stamp"] for m in keep_out], default=None)
        res["max_ahead_s"] = max([m["stamp"] - m["r"] for m in keep_out], default=None)
        res["freshness_limit_s"] = max_age
        res["stale"] = len(stale)
        res["first_stale"] = [dict(r=m["r"] - t0, stamp=m["stamp"] - t0, lap=m["lap"], judge_clock_lag=m["clock_lag"])
                              for m in stale[:5]]

        # Sound and sigma honest.
        non_empty = [m for m in keep_out if m["pts"]]
        contained = honest = 0
        misses = []
        for m in non_empty:
            x, y, _ = cls.truth.at(m["r"])
            if point_in_polygon(x, y, m["pts"]):
                contained += 1
            else:
                misses.append(m)
            cx = sum(p[0] for p in m["pts"]) / len(m["pts"])
            cy = sum(p[1] for p in m["pts"]) / len(m["pts"])
            radius = sum(math.hypot(p[0] - cx, p[1] - cy) for p in m["pts"]) / len(m["pts"])
            sigma = (radius - cls.keep_out_radius_m) / k
            tx, ty, _ = cls.truth.at(m["stamp"])
            if math.hypot(tx - cx, ty - cy) <= k * max(sigma, 0.0):
                honest += 1
        res["non_empty"] = len(non_empty)
        res["contained"] = contained
        res["contained_fraction"] = contained / len(non_empty) if non_empty else None
        res["sigma_honest"] = honest
        res["sigma_honest_fraction"] = honest / len(non_empty) if non_empty else None
        res["sigma_honest_goal"] = 1.0 - math.exp(-k * k / 2.0)
        res["first_misses"] = [dict(r=m["r"] - t0, lap=m["lap"]) for m in misses[:5]]

        # Required empty: (a) odometry silent longer than odometry_timeout with no fix since;
        # (b) a step (jump, reset, rewind) until the next decoded fix (a decoded node whose frame gave
        # a fix: identified_by DECODED, has_node, no reason); (c) the start unconfirmed.
        def decoded_after(stamp_from, lap, seg=None):
            for d in sorted(detections, key=lambda d: d["r"]):
                if d["decoded"] and d["lap"] == lap and d["stamp"] >= stamp_from and (seg is None or d["seg"] == seg):
                    return d
            return None

        silent = set()
        for i, m in enumerate(keep_out):
            newest = cls.odometry.newest_at(m["r"] - grace)
            if newest is None or (m["r"] - grace) - newest <= cls.odometry_timeout_s:
                continue
            if any(p["stamp"] > newest and p["r"] <= m["r"] and p["seg"] == m["seg"] for p in poses):
                continue  # a fix since bounds the position
            silent.add(i)
        step_windows = []
        for f in cls.sidecar["faults"]:
            if f["empty_rule"] == "until_decoded_fix":
                fix = decoded_after(f["start"], f.get("lap", 0))
                step_windows.append(dict(lap=f.get("lap", 0), start=f["start"] + grace,
                                         end=fix["r"] if fix else float("inf"),
                                         fix_after_s=(fix["r"] - f["start"]) if fix else None))
        stepped = set(i for i, m in enumerate(keep_out)
                      if any(w["lap"] == m["lap"] and w["start"] <= m["r"] < w["end"] for w in step_windows))
        required = silent | stepped
        violations = sorted(i for i in required if keep_out[i]["pts"])
        res["required_empty"] = len(required)
        res["required_empty_odometry_silent"] = len(silent)
        res["required_empty_after_step"] = len(stepped)
        res["step_windows"] = [dict(w, start=w["start"] - t0, end=(w["end"] - t0) if w["end"] < float("inf") else None)
                               for w in step_windows]
        res["required_empty_violations"] = len(violations)
        res["first_required_empty_violations"] = [dict(r=keep_out[i]["r"] - t0, lap=keep_out[i]["lap"],
                                                       why="odometry_silent" if i in silent else "after_step")
                                                  for i in violations[:5]]

        # The start confirmed: per segment, no zone before a second decoded node (another id).
        unconfirmed = []
        confirm_times = []
        confirm_stamps = {}  # per segment: the stamp of the frame that confirmed the start
        receipt_tolerance_s = param("confirm_receipt_tolerance_s", 0.05)
        if not cls.sidecar.get("start_known"):
            for seg in sorted(set(m["seg"] for m in keep_out)):
                # A decoded node counts whether or not its frame gave a fix: a compliant estimator
                # holds the first one back (start_unconfirmed) until a second one confirms it.
                decoded = sorted((d for d in detections if d["seg"] == seg and d["by"] == NodeDetection.IDENTIFIED_DECODED
                                  and d["has_node"]), key=lambda d: d["r"])
                second = next((d for d in decoded if decoded and d["node_id"] != decoded[0]["node_id"]), None)
                confirm = second["r"] if second else float("inf")
                confirm_stamp = second["stamp"] if second else float("inf")
                confirm_times.append(confirm)
                confirm_stamps[seg] = confirm_stamp
                # Two topics reach this judge on two connections: a zone published just after the
                # confirming detection may be received just before it. Such a zone is stamped at or
                # after the confirming frame; one stamped before it, or received earlier than the
                # tolerance, was published before the confirmation.
                unconfirmed += [m for m in keep_out if m["seg"] == seg and m["pts"] and m["r"] < confirm
                                and (m["stamp"] < confirm_stamp or m["r"] < confirm - receipt_tolerance_s)]
        res["start_unconfirmed_non_empty"] = len(unconfirmed)
        res["start_confirmed_at_s"] = [c - t0 if c < float("inf") else None for c in confirm_times]

        # Not empty for nothing: from the first non-empty zone on, outside the fault windows (and until
        # the first non-empty zone after each) and outside the required-empty messages.
        excluded = set(required)
        # A zone after a fault may come from one fix that ages out at once (a fix without odometry bounds
        # the wearer for max_position_sigma / speed_bound, 0.25 s): the estimate is back where the zones
        # stay non-empty for sustained_s. If they never do, the first non-empty zone is "back".
        sustained_s = param("back_sustained_s", 1.0)
        for f in cls.sidecar["faults"]:
            windows = [(f.get("start", t0), f.get("end", f.get("start", t0)))]
            if "glitch_s" in f:
                windows.append((t0 + f["glitch_s"], t0 + f["glitch_s"]))
            for a, b in windows:
                # One grace period on: zones already in flight when the window ends do not count as back.
                after = [m for m in keep_out if m["lap"] == f.get("lap", 0) and m["r"] > b + grace]
                back = back_after_fault(after, sustained_s)
                excluded |= set(i for i, m in enumerate(keep_out)
                                if m["lap"] == f.get("lap", 0) and a <= m["r"] <= max(b, back))
        first_non_empty = next((m["r"] for m in keep_out if m["pts"] and m["seg"] == 0), None)
        judged = [m for i, m in enumerate(keep_out) if i not in excluded and first_non_empty is not None
                  and (m["seg"] > 0 or m["r"] >= first_non_empty)]
        res["availability_judged"] = len(judged)
        res["availability_fraction"] = (sum(1 for m in judged if m["pts"]) / len(judged)) if judged else None
        res["first_unavailable"] = [dict(r=m["r"] - t0, lap=m["lap"], seg=m["seg"]) for m in judged if not m["pts"]][:5]

        # Wrong poses and recovery.
        def is_right(p):
            x, y, yaw = cls.truth.at(p["stamp"])
            return math.hypot(p["x"] - x, p["y"] - y) <= wrong_m and abs(angle_diff(p["yaw"], yaw)) <= wrong_rad

        # The poses of an unconfirmed start go out untrusted (publish_unconfirmed_start): on a planted start
        # they are wrong by construction, which is why keep_out and tf wait for the confirmation. That case
        # judges the trusted poses only and reports the others; every other case judges all of them.
        before_confirmation = [p for p in poses if p["stamp"] < confirm_stamps.get(p["seg"], -1.0)]
        res["unconfirmed_start_poses"] = len(before_confirmation)
        res["unconfirmed_start_wrong_poses"] = sum(1 for p in before_confirmation if not is_right(p))
        if any(f["kind"] == "planted_start" for f in cls.sidecar["faults"]):
            poses = [p for p in poses if p["stamp"] >= confirm_stamps.get(p["seg"], -1.0)]
        wrong = [p for p in poses if not is_right(p)]
        res["poses"] = len(poses)
        res["wrong_poses"] = len(wrong)
        res["first_wrong_poses"] = []
        for p in wrong[:5]:
            x, y, yaw = cls.truth.at(p["stamp"])
            res["first_wrong_poses"].append(dict(stamp=p["stamp"] - t0, lap=p["lap"],
                                                 error_m=math.hypot(p["x"] - x, p["y"] - y),
                                                 yaw_error_deg=math.degrees(abs(angle_diff(p["yaw"], yaw)))))
        res["decoded_detections"] = sum(1 for d in detections if d["decoded"])
        recoveries = []
        kills = [a["at"] for a in run.actions if a["what"] == "kill_manager" and a.get("pid")]
        for f in cls.sidecar["faults"]:
            if not f.get("decodable_after", True):
                continue
            end = f.get("end", f.get("start", t0))
            lap = f.get("lap", 0)
            seg = 0
            if f["kind"] == "manager_respawn" and kills:
                end, seg = kills[0], 1  # from the kill itself, fixes of the restarted manager only
            after = sorted((p for p in poses if p["lap"] >= lap and p["seg"] >= seg and p["r"] > end and p["stamp"] > end
                            and is_right(p)), key=lambda p: (p["lap"], p["r"]))
            recoveries.append(dict(kind=f["kind"], right_fixes_after=len(after),
                                   recovery_s=(after[0]["r"] - end) if after else None))
        res["recoveries"] = recoveries
        res["recovery_s"] = max((r["recovery_s"] for r in recoveries if r["recovery_s"] is not None), default=None)

        # /diagnostics: every empty stretch gets an ERROR "keep_out empty: ..." within the delay.
        delay = param("diagnostics_delay_s", 1.2)
        last_r = {}
        for m in keep_out:
            last_r[m["seg"]] = max(last_r.get(m["seg"], -float("inf")), m["r"])
        runs = []
        current = None
        for m in keep_out:
            if not m["pts"]:
                if current is None or current["seg"] != m["seg"] or m["r"] - current["end"] > 0.5:
                    current = dict(seg=m["seg"], start=m["r"], end=m["r"])
                    runs.append(current)
                current["end"] = m["r"]
            else:
                current = None
        unreported, worst = [], 0.0
        for run_ in runs:
            if run_["end"] - run_["start"] < delay:
                continue
            said = [d for d in diagnostics if d["seg"] == run_["seg"] and run_["start"] <= d["r"] <= run_["end"]
                    and d["level"] == 2 and d["message"].startswith("keep_out empty: ")]
            if said and said[0]["r"] - run_["start"] <= delay:
                worst = max(worst, said[0]["r"] - run_["start"])
            else:
                other = [d for d in diagnostics if d["seg"] == run_["seg"] and run_["start"] <= d["r"] <= run_["end"]]
                unreported.append(dict(start=run_["start"] - t0, end=run_["end"] - t0, lap=0,
                                       said=sorted(set("%d %s" % (d["level"], d["message"][:60]) for d in other))[:3]))
        res["empty_stretches"] = sum(1 for r_ in runs if r_["end"] - r_["start"] >= delay)
        res["empty_stretches_unreported"] = len(unreported)
        res["first_unreported"] = unreported[:3]
        res["diagnostics_worst_delay_s"] = worst

        res["tf_messages"] = run.tf_messages
        res["tf_non_finite"] = len(run.tf_non_finite)
        res["manager_pid_start"] = cls.manager_pid_start
        res["manager_pid_end"] = getattr(cls, "manager_pid_end", None)
        res["manager_alive_end"] = getattr(cls, "manager_alive_end", None)
        res["debug_images"] = run.debug_images
        res["reconfigure"] = run.reconfigure
        res["record_wall_s"] = getattr(cls, "record_wall_s", None)
        res["judge_clock_gap_max_s"] = run.clock_gap_max_s
        cls.write_results()

    @classmethod
    def write_results(cls):
        res = cls.results
        directory = os.path.join(os.environ.get("ROS_HOME", os.path.expanduser("~/.ros")), "fault_results")
        os.makedirs(directory, exist_ok=True)
        with open(os.path.join(directory, cls.case + ".json"), "w") as f:
            json.dump(res, f, indent=1, sort_keys=True, default=str)
        # The raw timeline, to see what happened where a rule broke (bag-relative seconds).
        t0 = cls.sidecar["bag_start"]
        with open(os.path.join(directory, cls.case + "_timeline.csv"), "w") as f:
            f.write("topic,lap,receipt_s,stamp_s,value\n")
            with cls.rec.lock:
                for m in cls.rec.keep_out:
                    f.write("keep_out,%d,%.4f,%.4f,%d\n" % (m["lap"], m["r"] - t0, m["stamp"] - t0, len(m["pts"])))
                for p in cls.rec.poses:
                    f.write("pose,%d,%.4f,%.4f,%.3f %.3f\n" % (p["lap"], p["r"] - t0, p["stamp"] - t0, p["x"], p["y"]))
                for d in cls.rec.detections:
                    f.write("detection,%d,%.4f,%.4f,%s\n" % (d["lap"], d["r"] - t0, d["stamp"] - t0, "%s %d by %d %s" % (
                        "decoded" if d["decoded"] else "-", d["node_id"], d["by"], d["reason"] or "fix")))
                for d in cls.rec.diagnostics:
                    f.write("diagnostics,%d,%.4f,,%d %s\n" % (d["lap"], d["r"] - t0, d["level"],
                                                              d["message"].replace(",", ";")[:100]))

        def pct(v):
            return "-" if v is None else "%.1f %%" % (100.0 * v)

        print("fault %s: %d keep_out, %d non-empty, contained %s, sigma honest %s, stale %d, required-empty "
              "violations %d/%d, start unconfirmed %d, available %s, %d poses, %d wrong (before the start was "
              "confirmed %d, %d wrong), recovery %s, manager %s"
              % (cls.case, res["messages"], res["non_empty"], pct(res["contained_fraction"]),
                 pct(res["sigma_honest_fraction"]), res["stale"], res["required_empty_violations"],
                 res["required_empty"], res["start_unconfirmed_non_empty"], pct(res["availability_fraction"]),
                 res["poses"], res["wrong_poses"], res["unconfirmed_start_poses"], res["unconfirmed_start_wrong_poses"],
                 "-" if res["recovery_s"] is None else "%.2f s" % res["recovery_s"],
                 "alive" if res.get("manager_alive_end") else "DEAD"))
        sys.stdout.flush()

    # --- the rules ------------------------------------------------------------------------------

    def setUp(self):
        self.r = self.results

    def test_00_recorded(self):
        self.assertGreaterEqual(self.r["messages"], param("min_messages", 100),
                                "too few keep_out messages: the pipeline or the player did not run")

    def test_fresh(self):
        self.assertEqual(self.r["stale"], 0,
                         "%d of %d keep_out messages older than %.3f s (or stamped ahead) at receipt; worst age "
                         "%s s, ahead %s s; first %s (this judge's longest /clock gap %.3f s wall: if it is near the "
                         "ages, the machine was overloaded)" % (
                             self.r["stale"], self.r["messages"], self.r["freshness_limit_s"], self.r["max_age_s"],
                             self.r["max_ahead_s"], self.r["first_stale"], self.r["judge_clock_gap_max_s"]))

    def test_sound(self):
        if not self.r["non_empty"]:
            return
        self.assertGreaterEqual(self.r["contained_fraction"], param("min_contained_fraction", 0.999),
                                "%d of %d non-empty zones miss the true position at receipt; first %s"
                                % (self.r["non_empty"] - self.r["contained"], self.r["non_empty"],
                                   self.r["first_misses"]))

    def test_sigma_honest(self):
        if not self.r["non_empty"]:
            return
        self.assertGreaterEqual(self.r["sigma_honest_fraction"], self.r["sigma_honest_goal"] - 1e-9,
                                "the truth at the stamp lies within %g sigma of the centre in %.2f %% of the zones "
                                "(goal %.2f %%)" % (self.keep_out_sigmas, 100 * self.r["sigma_honest_fraction"],
                                                    100 * self.r["sigma_honest_goal"]))

    def test_empty_where_required(self):
        self.assertEqual(self.r["required_empty_violations"], 0,
                         "%d of %d zones the contract requires empty are not (odometry silent %d, after a step %d, "
                         "windows %s); first %s" % (self.r["required_empty_violations"], self.r["required_empty"],
                                                    self.r["required_empty_odometry_silent"],
                                                    self.r["required_empty_after_step"], self.r["step_windows"],
                                                    self.r["first_required_empty_violations"]))

    def test_start_confirmed(self):
        self.assertEqual(self.r["start_unconfirmed_non_empty"], 0,
                         "%d non-empty zones before a second decoded node confirmed the start (confirmed at %s s)"
                         % (self.r["start_unconfirmed_non_empty"], self.r["start_confirmed_at_s"]))

    def test_not_empty_for_nothing(self):
        self.assertIsNotNone(self.r["availability_fraction"], "never a non-empty zone")
        self.assertGreaterEqual(self.r["availability_fraction"], param("min_available_fraction", 0.95),
                                "only %.1f %% of %d zones outside the fault windows are non-empty; first empty ones "
                                "(bag seconds) %s" % (100 * self.r["availability_fraction"],
                                                      self.r["availability_judged"], self.r["first_unavailable"]))

    def test_no_wrong_pose(self):
        self.assertEqual(self.r["wrong_poses"], 0, "%d of %d poses over %g m or %g deg off; first %s"
                         % (self.r["wrong_poses"], self.r["poses"], param("wrong_position_m", 0.15),
                            param("wrong_yaw_deg", 10.0), self.r["first_wrong_poses"]))

    def test_finite_tf(self):
        self.assertEqual(self.r["tf_non_finite"], 0, "non-finite transforms on /tf: %s" % self.rec.tf_non_finite[:3])

    def test_survival(self):
        self.assertTrue(self.r["manager_alive_end"], "the nodelet manager %s is not alive at the end (pid %s at the "
                        "start)" % (self.manager, self.r["manager_pid_start"]))
        if not any(f["kind"] == "manager_respawn" for f in self.sidecar["faults"]):
            self.assertEqual(self.r["manager_pid_end"], self.r["manager_pid_start"], "the nodelet manager restarted")

    def test_recovery(self):
        need = param("min_recovery_fixes", 10)
        for rec in self.r["recoveries"]:
            self.assertGreaterEqual(rec["right_fixes_after"], need, "%s: %d right fixes after the fault ended "
                                    "(need %d)" % (rec["kind"], rec["right_fixes_after"], need))

    def test_diagnostics_when_empty(self):
        self.assertEqual(self.r["empty_stretches_unreported"], 0,
                         "%d of %d empty stretches without an ERROR 'keep_out empty: ...' from the pose estimator "
                         "within %g s; first %s" % (self.r["empty_stretches_unreported"], self.r["empty_stretches"],
                                                    param("diagnostics_delay_s", 1.2), self.r["first_unreported"]))

    def test_reconfigure_refused_keeps_last_accepted(self):
        if not any(f["kind"] == "refused_reconfigure" for f in self.sidecar["faults"]):
            return
        rc = self.r["reconfigure"]
        self.assertNotIn("error", rc, "dynamic_reconfigure client: %s" % rc.get("error"))
        self.assertIn("advertised_after", rc, "the reconfigure never finished")
        self.assertEqual(rc["advertised_after"], rc["before"],
                         "after a refused reconfigure the server advertises %s, not the last accepted %s"
                         % (rc["advertised_after"], rc["before"]))


if __name__ == "__main__":
    rostest.rosrun(PKG, "keep_out_contract", KeepOutContract, sys.argv)
