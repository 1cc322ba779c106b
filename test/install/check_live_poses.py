#!/usr/bin/env python3
"""Live check of an installed pipeline: while a bag plays into localization.launch, every
ground_node/pose is compared with /ground_truth/pose at its stamp. Exits 0 when at least
--min-poses poses arrived before --timeout seconds (wall) and none is more than --max-error-m
off the truth; prints one line of figures either way."""
import argparse
import bisect
import math
import sys
import threading
import time

import rospy
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--min-poses", type=int, default=20)
    parser.add_argument("--max-error-m", type=float, default=0.15)
    parser.add_argument("--timeout", type=float, default=120.0, help="wall seconds")
    args = parser.parse_args(rospy.myargv()[1:])

    rospy.init_node("install_smoke_pose_check")
    lock = threading.Lock()
    truth_stamps, truth_xy, poses = [], [], []

    def on_truth(msg):
        p = msg.pose.position if isinstance(msg, PoseStamped) else msg.pose.pose.position
        with lock:
            truth_stamps.append(msg.header.stamp.to_sec())
            truth_xy.append((p.x, p.y))

    def on_pose(msg):
        with lock:
            poses.append((msg.header.stamp.to_sec(), msg.pose.pose.position.x, msg.pose.pose.position.y))

    rospy.Subscriber("/ground_truth/pose", PoseStamped, on_truth, queue_size=200)
    rospy.Subscriber("ground_node/pose", PoseWithCovarianceStamped, on_pose, queue_size=200)
    deadline = time.time() + args.timeout
    while time.time() < deadline and not rospy.is_shutdown():
        with lock:
            if len(poses) >= args.min_poses and truth_stamps and truth_stamps[-1] > poses[-1][0]:
                break
        time.sleep(0.2)

    with lock:
        errors = []
        for stamp, x, y in poses:
            i = bisect.bisect_left(truth_stamps, stamp)
            best = None
            for j in (i - 1, i):
                if 0 <= j < len(truth_stamps) and (best is None or abs(truth_stamps[j] - stamp) < abs(truth_stamps[best] - stamp)):
                    best = j
            if best is None or abs(truth_stamps[best] - stamp) > 0.05:
                continue  # no truth near this stamp (yet)
            tx, ty = truth_xy[best]
            errors.append(math.hypot(x - tx, y - ty))
    worst = max(errors) if errors else float("nan")
    print("install smoke: %d poses, %d judged against the truth, worst %.3f m (limit %.2f m, need %d poses)"
          % (len(poses), len(errors), worst, args.max_error_m, args.min_poses))
    ok = len(errors) >= args.min_poses and worst <= args.max_error_m
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
