#!/usr/bin/env python3
"""rostest (fleet_bag.test): three workers' pipelines in one graph on a 3-worker simulated bag.

Waits (wall-clock limit, failing) until every worker's every image has its NodeDetection, then checks:
- each worker's fixes against its own ground truth (position, yaw; tolerances are test params), and a
  minimum number of fixes per worker;
- no cross-talk: each worker's detections come from its own camera frame, its tf topic carries only its
  own frames, and its pipeline listens to its own tf topic, not the shared /tf (the demultiplexer design);
- the KeepOutAggregator lists every expected worker in every message, in order, the absent one UNKNOWN
  ("never heard"), and every VALID zone holds its worker's true position at the zone's stamp.
"""
import bisect
import math
import threading
import time
import unittest

import rosbag
import rosgraph
import rospy
import rostest
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from ground_node_localization.msg import KeepOut, KeepOutArray, NodeDetection
from nav_msgs.msg import Odometry
from tf2_msgs.msg import TFMessage


def yaw_of(q):
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def angle_diff(a, b):
    return math.remainder(a - b, 2.0 * math.pi)


def distance_outside(px, py, polygon):
    """0 inside the polygon, else the distance to its boundary (metres)."""
    inside = False
    n = len(polygon)
    best = float("inf")
    for i in range(n):
        ax, ay = polygon[i]
        bx, by = polygon[(i + 1) % n]
        if (ay > py) != (by > py) and px < ax + (py - ay) * (bx - ax) / (by - ay):
            inside = not inside
        dx, dy = bx - ax, by - ay
        length2 = dx * dx + dy * dy
        t = 0.0 if length2 == 0 else max(0.0, min(1.0, ((px - ax) * dx + (py - ay) * dy) / length2))
        best = min(best, math.hypot(px - (ax + t * dx), py - (ay + t * dy)))
    return 0.0 if inside else best


class Worker:
    def __init__(self, name, bag):
        self.name = name
        self.truth = {}  # stamp ns -> (x, y, yaw)
        for _, m, _ in bag.read_messages(topics=["/%s/ground_truth/pose" % name]):
            self.truth[m.header.stamp.to_nsec()] = (m.pose.position.x, m.pose.position.y, yaw_of(m.pose.orientation))
        self.truth_stamps = sorted(self.truth)
        self.images = sum(1 for _ in bag.read_messages(topics=["/%s/camera/camera_info" % name]))
        self.poses, self.detections, self.tf_children = [], [], set()

    def truth_at(self, stamp_ns):
        """Linear interpolation between the truth samples around stamp_ns (30 Hz and image stamps)."""
        i = bisect.bisect_left(self.truth_stamps, stamp_ns)
        if i < len(self.truth_stamps) and self.truth_stamps[i] == stamp_ns:
            return self.truth[stamp_ns]
        if i == 0 or i == len(self.truth_stamps):
            return None
        a, b = self.truth_stamps[i - 1], self.truth_stamps[i]
        f = (stamp_ns - a) / float(b - a)
        (ax, ay, _), (bx, by, _) = self.truth[a], self.truth[b]
        return (ax + f * (bx - ax), ay + f * (by - ay), None)


class FleetBag(unittest.TestCase):
    def test_each_worker_localizes_on_its_own_data(self):
        bag_path = rospy.get_param("~bag")
        names = rospy.get_param("~workers").split()
        absent = rospy.get_param("~absent_worker")
        max_position_error_m = rospy.get_param("~max_position_error_m")
        max_yaw_error_rad = math.radians(rospy.get_param("~max_yaw_error_deg"))
        min_fixes = rospy.get_param("~min_fixes")
        min_valid_zones = rospy.get_param("~min_valid_zones")
        max_zone_miss_m = rospy.get_param("~max_zone_miss_m")
        max_missing = rospy.get_param("~max_missing_detections", 0)
        with rosbag.Bag(bag_path) as bag:
            workers = {n: Worker(n, bag) for n in names}
        lock = threading.Lock()
        arrays = []
        subscribers = []

        def keep(worker, field):
            def callback(message):
                with lock:
                    getattr(worker, field).append(message)
            return callback

        def on_tf(worker):
            def callback(message):
                with lock:
                    worker.tf_children.update(t.child_frame_id for t in message.transforms)
            return callback

        def on_array(message):
            with lock:
                arrays.append(message)

        for n, w in workers.items():
            subscribers.append(rospy.Subscriber("/%s/ground_node/pose" % n, PoseWithCovarianceStamped, keep(w, "poses"),
                                                queue_size=500))
            subscribers.append(rospy.Subscriber("/%s/ground_node/detections" % n, NodeDetection,
                                                keep(w, "detections"), queue_size=500))
            subscribers.append(rospy.Subscriber("/%s/tf" % n, TFMessage, on_tf(w), queue_size=1000))
            # rosbag play --wait-for-subscribers waits for a listener on every topic of the bag, these too.
            subscribers.append(rospy.Subscriber("/%s/ground_truth/pose" % n, PoseStamped, lambda m: None))
            subscribers.append(rospy.Subscriber("/%s/vo/odom" % n, Odometry, lambda m: None))
        subscribers.append(rospy.Subscriber("keep_out_array", KeepOutArray, on_array, queue_size=1000))

        # Every frame, or all but max_missing_detections of them once no new detection came for 3 s:
        # the camera subscription's queue (2, as a camera driver's) drops a frame when the three
        # pipelines and the player starve one pipeline, as ROS does with any late subscriber.
        deadline = time.time() + 120.0
        last_count, last_change = -1, time.time()
        while time.time() < deadline and not rospy.is_shutdown():
            with lock:
                counts = [len(w.detections) for w in workers.values()]
                if all(len(w.detections) >= w.images for w in workers.values()):
                    break
                if all(len(w.detections) >= w.images - max_missing for w in workers.values()) \
                        and time.time() - last_change > 3.0:
                    break
            if sum(counts) != last_count:
                last_count, last_change = sum(counts), time.time()
            time.sleep(0.1)

        # The tf design: each pipeline listens to its own tf topic, none to the shared /tf.
        _, subscriptions, _ = rosgraph.Master("/test_fleet_bag").getSystemState()
        subscribers_of = {topic: set(nodes) for topic, nodes in subscriptions}
        for n in names:
            manager = "/%s/ground_node_manager" % n
            self.assertIn(manager, subscribers_of.get("/%s/tf" % n, set()), "%s does not listen to /%s/tf" % (manager, n))
            self.assertIn(manager, subscribers_of.get("/%s/tf_static" % n, set()))
            self.assertNotIn(manager, subscribers_of.get("/tf", set()), "%s still listens to the shared /tf" % manager)

        with lock:
            for n, w in workers.items():
                self.assertGreaterEqual(len(w.detections), w.images - max_missing,
                                        "%s: %d of %d frames have a detection (%d may be dropped)"
                                        % (n, len(w.detections), w.images, max_missing))
                frames = {d.header.frame_id for d in w.detections}
                self.assertEqual(frames, {"%s/down_camera_optical" % n}, "%s processed frames of %s" % (n, frames))
                self.assertTrue(w.tf_children, "nothing arrived on /%s/tf" % n)
                strangers = {c for c in w.tf_children if not c.startswith(n + "/")}
                self.assertFalse(strangers, "/%s/tf carries other workers' frames: %s" % (n, strangers))
                errors = []
                for p in w.poses:
                    self.assertEqual(p.header.frame_id, "map")
                    truth = w.truth_at(p.header.stamp.to_nsec())
                    self.assertIsNotNone(truth, "%s: no truth at fix stamp %s" % (n, p.header.stamp))
                    position = math.hypot(p.pose.pose.position.x - truth[0], p.pose.pose.position.y - truth[1])
                    yaw = abs(angle_diff(yaw_of(p.pose.pose.orientation), truth[2]))
                    errors.append(position)
                    self.assertLessEqual(position, max_position_error_m, "%s: fix at %s is %.3f m off its own truth"
                                         % (n, p.header.stamp, position))
                    self.assertLessEqual(yaw, max_yaw_error_rad, "%s: fix at %s is %.1f deg off" %
                                         (n, p.header.stamp, math.degrees(yaw)))
                self.assertGreaterEqual(len(w.poses), min_fixes, "%s: %d fixes of %d frames" % (n, len(w.poses),
                                                                                               w.images))
                errors.sort()
                rospy.loginfo("%s: %d fixes of %d frames, position error median %.1f mm, max %.1f mm", n,
                              len(w.poses), w.images, 1000 * errors[len(errors) // 2], 1000 * errors[-1])

            self.assertTrue(arrays, "no keep_out_array")
            expected = names + [absent]
            valid = {n: 0 for n in names}
            worst_miss = 0.0
            for a in arrays:
                self.assertEqual([e.worker for e in a.workers], expected)
                last = a.workers[-1]
                self.assertEqual(last.state, KeepOut.UNKNOWN)
                self.assertIn("never heard", last.reason)
                for e in a.workers[:-1]:
                    if e.state != KeepOut.VALID:
                        self.assertTrue(e.reason, "%s %d without a reason" % (e.worker, e.state))
                        self.assertFalse(e.zone.polygon.points, "%s: a zone handed on while not VALID" % e.worker)
                        continue
                    valid[e.worker] += 1
                    truth = workers[e.worker].truth_at(e.zone.header.stamp.to_nsec())
                    if truth is None:
                        continue  # stamped after the walk's last truth sample
                    miss = distance_outside(truth[0], truth[1], [(q.x, q.y) for q in e.zone.polygon.points])
                    worst_miss = max(worst_miss, miss)
                    self.assertLessEqual(miss, max_zone_miss_m, "%s: VALID zone at %s misses the wearer by %.3f m"
                                         % (e.worker, e.zone.header.stamp, miss))
            for n in names:
                self.assertGreaterEqual(valid[n], min_valid_zones, "%s VALID in %d of %d arrays" % (n, valid[n],
                                                                                                  len(arrays)))
            rospy.loginfo("keep_out_array: %d messages, VALID per worker %s, worst miss %.3f m", len(arrays), valid,
                          worst_miss)


if __name__ == "__main__":
    rospy.init_node("test_fleet_bag")
    rostest.rosrun("ground_node_localization", "fleet_bag", FleetBag)
