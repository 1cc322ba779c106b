#!/usr/bin/env python3
"""The README's fault table from the judge's results.

    summarize.py [DIR]      (DIR: $ROS_HOME/fault_results, written by test_keep_out_contract.py)

prints one Markdown row per case: the fault, what the package did (the rules it broke, the
zone's state in the fault), the keep-out containment and the recovery time. Python 3.8.
"""
import glob
import json
import os
import sys

ORDER = ["baseline", "odom_freeze", "odom_freeze_binned", "odom_jump", "odom_reset", "odom_lag", "camera_stop", "camera_clock",
         "tf_static_late", "bag_loop", "manager_respawn", "malformed_frames", "bad_camera_info", "bad_initialpose",
         "refused_reconfigure", "planted_offset", "planted_start"]


def pct(n, d):
    return "-" if not d else "%d / %d (%.1f %%)" % (n, d, 100.0 * n / d)


def what_it_did(r):
    broken = []
    if r.get("aborted"):
        broken.append("**the launch ended early** (a required nodelet or the manager died)")
    if r.get("manager_alive_end") is False:
        broken.append("**manager dead at the end**")
    if r.get("stale"):
        broken.append("%d stale zones (age up to %.2f s)" % (r["stale"], max(r.get("max_age_s") or 0, r.get("max_ahead_s") or 0)))
    if r.get("required_empty_violations"):
        broken.append("non-empty in %d of %d zones that must be empty" % (r["required_empty_violations"],
                                                                          r["required_empty"]))
    if r.get("start_unconfirmed_non_empty"):
        broken.append("zone before the start was confirmed (%d)" % r["start_unconfirmed_non_empty"])
    if r.get("sigma_honest_fraction") is not None and r["sigma_honest_fraction"] < r.get("sigma_honest_goal", 0):
        broken.append("sigma too small: the truth within %g sigma in %.1f %% (goal %.1f %%)" % (
            r.get("keep_out_sigmas", 3), 100 * r["sigma_honest_fraction"], 100 * r["sigma_honest_goal"]))
    if r.get("wrong_poses"):
        broken.append("%d wrong poses" % r["wrong_poses"])
    if r.get("tf_non_finite"):
        broken.append("%d non-finite /tf" % r["tf_non_finite"])
    if r.get("empty_stretches_unreported"):
        broken.append("%d empty stretches without a diagnostics ERROR" % r["empty_stretches_unreported"])
    if r.get("availability_fraction") is not None and r["availability_fraction"] < 0.95:
        broken.append("available only %.0f %% of the time outside the fault" % (100 * r["availability_fraction"]))
    rc = r.get("reconfigure") or {}
    if rc.get("advertised_after") is not None and rc.get("advertised_after") != rc.get("before"):
        broken.append("reconfigure server advertises the refused values %s" % rc["advertised_after"])
    for rec in r.get("recoveries", []):
        if rec["right_fixes_after"] < 10:
            broken.append("%d right fixes after the fault" % rec["right_fixes_after"])
    if r.get("required_empty") and not r.get("required_empty_violations"):
        broken.insert(0, "empty while required (%d zones)" % r["required_empty"])
    return "; ".join(broken) if broken else "kept the contract"


def main():
    directory = sys.argv[1] if len(sys.argv) > 1 else os.path.join(
        os.environ.get("ROS_HOME", os.path.expanduser("~/.ros")), "fault_results")
    results = {}
    for path in glob.glob(os.path.join(directory, "*.json")):
        with open(path) as f:
            r = json.load(f)
        results[r.get("case", os.path.basename(path)[:-5])] = r
    if not results:
        sys.exit("summarize.py: no results in %s" % directory)
    print("| fault | what the package did | keep-out holds the truth | recovery |")
    print("| --- | --- | --- | --- |")
    for case in sorted(results, key=lambda c: (ORDER.index(c) if c in ORDER else len(ORDER), c)):
        r = results[case]
        rec = r.get("recovery_s")
        print("| %s: %s | %s | %s | %s |" % (
            case, r.get("description", ""), what_it_did(r), pct(r.get("contained", 0), r.get("non_empty", 0)),
            "-" if rec is None else "%.1f s" % rec))


if __name__ == "__main__":
    main()
