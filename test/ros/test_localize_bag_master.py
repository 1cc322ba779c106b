#!/usr/bin/python3
"""localize_bag never touches a live system, and every failure ends cleanly.

A rosmaster of this test's own (a free port) stands for the live system, with a parameter set before.
While localize_bag runs beside it, the test polls that master's parameters and its system state (publishers,
subscribers, services) every 0.1 s:
- by default (a private master): nothing appears on the live master at all, /use_sim_time included;
- with --master: what appears lies under /localize_bag_<pid>/ only (and something does: the run used this
  master), /use_sim_time is never set, and at the end the parameters are as before.
Failures: bad arguments (exit 2), a bag with a corrupt chunk (exit 1), a write failure (a file size limit
hit mid-run, and /dev/full; exit 1), SIGINT and SIGTERM mid-run (exit 130, the output bag closed and
readable): each ends with a one-line reason on stderr and leaves no private rosmaster behind.

  test_localize_bag_master.py --bag B --node-map N --localize-bag EXE [--gtest_output=xml:FILE]
"""
import argparse
import os
import re
import resource
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import unittest
import xmlrpc.client

CONFIG = {}
CALLER = "/test_localize_bag_master"


def free_port():
    s = socket.socket()
    s.bind(("localhost", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def port_open(port):
    s = socket.socket()
    s.settimeout(0.5)
    try:
        return s.connect_ex(("localhost", port)) == 0
    finally:
        s.close()


def rosmaster_processes(port):
    """Pids of processes whose command line is a rosmaster on this port."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open("/proc/%s/cmdline" % pid, "rb") as f:
                args = f.read().decode(errors="replace").split("\0")
        except OSError:
            continue
        if any("rosmaster" in a for a in args) and str(port) in args:
            found.append(int(pid))
    return found


class LiveMaster:
    def __init__(self, workdir):
        self.port = free_port()
        self.uri = "http://localhost:%d/" % self.port
        env = dict(os.environ, ROS_MASTER_URI=self.uri, ROS_HOME=workdir)
        self.proc = subprocess.Popen(["rosmaster", "--core", "-p", str(self.port)], env=env,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.proxy = xmlrpc.client.ServerProxy(self.uri)
        deadline = time.time() + 20
        while True:
            try:
                self.proxy.getPid(CALLER)
                break
            except OSError:
                if time.time() > deadline:
                    raise RuntimeError("the test's rosmaster did not come up")
                time.sleep(0.1)

    def params(self):
        return set(self.proxy.getParamNames(CALLER)[2])

    def names(self):
        """Every topic, service and node the master knows."""
        pubs, subs, srvs = self.proxy.getSystemState(CALLER)[2]
        names = set()
        for kind, entries in (("topic", pubs), ("topic", subs), ("service", srvs)):
            for name, nodes in entries:
                names.add((kind, name))
                names.update(("node", n) for n in nodes)
        return names

    def stop(self):
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def private_master_port(log):
    m = re.search(r"started a private rosmaster at http://localhost:(\d+)/", log)
    return int(m.group(1)) if m else None


class LocalizeBagBesideALiveMaster(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.workdir = tempfile.mkdtemp(prefix="localize_bag_master_test_")
        cls.master = LiveMaster(cls.workdir)
        cls.master.proxy.setParam(CALLER, "/site/preexisting", 7)
        cls.env = dict(os.environ, ROS_MASTER_URI=cls.master.uri, ROS_HOME=cls.workdir)
        cls.base_params = cls.master.params()
        cls.base_names = cls.master.names()

    @classmethod
    def tearDownClass(cls):
        cls.master.stop()
        shutil.rmtree(cls.workdir, ignore_errors=True)

    def command(self, *extra, bag=None, out=None):
        out = out or os.path.join(self.workdir, "out.bag")
        return [CONFIG["localize_bag"], "--node-map", CONFIG["node_map"], "--out", out] + list(extra) + \
               [bag or CONFIG["bag"]]

    def run_watched(self, cmd):
        """Runs cmd, polling the live master; (returncode, output, pid, params seen, names seen, use_sim_time seen)."""
        log_path = os.path.join(self.workdir, "run.log")
        with open(log_path, "w") as log:
            proc = subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT)
            params, names, sim_time = set(), set(), False
            deadline = time.time() + 240
            while proc.poll() is None:
                self.assertLess(time.time(), deadline, "localize_bag did not finish")
                params |= self.master.params()
                names |= self.master.names()
                sim_time = sim_time or self.master.proxy.hasParam(CALLER, "/use_sim_time")[2]
                time.sleep(0.1)
        with open(log_path) as f:
            output = f.read()
        return proc.returncode, output, proc.pid, params - self.base_params, names - self.base_names, sim_time

    def assert_no_private_master_left(self, output):
        port = private_master_port(output)
        if port is None:
            return
        self.assertFalse(rosmaster_processes(port), "a private rosmaster on port %d outlived localize_bag" % port)
        self.assertFalse(port_open(port), "port %d of the private rosmaster still answers" % port)

    def test_1_private_master_leaves_the_live_one_alone(self):
        code, output, _, params, names, sim_time = self.run_watched(self.command())
        self.assertEqual(code, 0, output[-3000:])
        self.assertIsNotNone(private_master_port(output), "no private master started:\n" + output[-2000:])
        self.assertFalse(params, "parameters appeared on the live master: %s" % sorted(params))
        self.assertFalse(names, "topics, services or nodes appeared on the live master: %s" % sorted(names)[:20])
        self.assertFalse(sim_time, "/use_sim_time was set on the live master")
        self.assertEqual(self.master.params(), self.base_params)
        self.assertEqual(self.master.proxy.getParam(CALLER, "/site/preexisting")[2], 7)
        self.assert_no_private_master_left(output)

    def test_2_master_option_stays_in_its_namespace(self):
        code, output, pid, params, names, sim_time = self.run_watched(self.command("--master"))
        self.assertEqual(code, 0, output[-3000:])
        self.assertIsNone(private_master_port(output), "--master started a private master")
        prefix = "/localize_bag_%d/" % pid
        outside = sorted(p for p in params if not p.startswith(prefix))
        self.assertFalse(outside, "parameters outside %s: %s" % (prefix, outside))
        outside = sorted(n for n in names if not n[1].startswith(prefix))
        self.assertFalse(outside, "names outside %s: %s" % (prefix, outside[:20]))
        self.assertTrue(any(n[1].startswith(prefix + "ground_node/") for n in names),
                        "nothing of the run seen on the master: did it use another one?")
        self.assertFalse(sim_time, "/use_sim_time was set on the live master")
        self.assertEqual(self.master.params(), self.base_params, "parameters left behind")
        self.assertEqual(self.master.proxy.getParam(CALLER, "/site/preexisting")[2], 7)

    def check_failure(self, cmd, code, reason_pattern, preexec_fn=None, env=None):
        run = subprocess.run(cmd, env=env or self.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             universal_newlines=True, timeout=240, preexec_fn=preexec_fn)
        errors = [l for l in run.stderr.splitlines() if l.startswith("localize_bag:")]
        self.assertEqual(run.returncode, code, "exit %d, wanted %d:\n%s" % (run.returncode, code, run.stderr[-2000:]))
        self.assertTrue(errors, "no reason on stderr:\n" + run.stderr[-2000:])
        self.assertRegex(errors[-1], reason_pattern)
        self.assertNotIn("terminate called", run.stderr)
        self.assert_no_private_master_left(run.stdout)
        return run

    def test_3_bad_arguments(self):
        for args, pattern in ((["--loops", "abc"], "--loops"), (["--loops", "0"], r"--loops must be in \[1"),
                              (["--frame-timeout", "-1"], "--frame-timeout"), (["--tf-mode", "up"], "--tf-mode"),
                              (["--no-such-option"], "no-such-option"), (["--master", "--private-master"], "exclude")):
            run = self.check_failure(self.command(*args), 2, pattern)
            self.assertIsNone(private_master_port(run.stdout), "a master started for bad arguments")
        self.check_failure([CONFIG["localize_bag"], "--node-map", CONFIG["node_map"], "--out", "x.bag", "a.bag",
                            "b.bag"], 2, "one input bag only")

    def test_4_corrupt_chunk(self):
        import rosbag
        corrupt = os.path.join(self.workdir, "corrupt.bag")
        shutil.copy(CONFIG["bag"], corrupt)
        with rosbag.Bag(CONFIG["bag"]) as b:
            chunks = b._chunks
        self.assertGreater(len(chunks), 4, "the test bag has too few chunks to corrupt one in the middle")
        with open(corrupt, "r+b") as f:  # the header of a chunk half-way through: its index stays intact
            f.seek(chunks[len(chunks) // 2].pos)
            f.write(b"\xff" * 64)
        self.check_failure(self.command("--quiet", bag=corrupt), 1, "cannot read input bag")

    def test_5_write_failures(self):
        out = os.path.join(self.workdir, "limited.bag")

        def limit_file_size():  # a full disk, for this process only: writes past 300 kB fail (EFBIG)
            resource.setrlimit(resource.RLIMIT_FSIZE, (300000, 300000))

        run = self.check_failure(self.command("--quiet", out=out), 1, "cannot write|rosbag reindex",
                                 preexec_fn=limit_file_size)
        self.assertRegex(run.stderr, "cannot write " + re.escape(out))
        self.check_failure(self.command("--quiet", out="/dev/full"), 1, "cannot write /dev/full")

    def interrupt(self, signal_number):
        out = os.path.join(self.workdir, "interrupted.bag")
        log_path = os.path.join(self.workdir, "interrupted.log")
        with open(log_path, "w") as log:
            proc = subprocess.Popen(self.command(out=out), env=self.env, stdout=log, stderr=subprocess.STDOUT)
            deadline = time.time() + 120
            # Mid-run: the first progress line (100 frames) is out.
            while proc.poll() is None and time.time() < deadline:
                with open(log_path) as f:
                    if re.search(r"localize_bag: \d+ / \d+ frames", f.read()):
                        break
                time.sleep(0.05)
            self.assertIsNone(proc.poll(), "localize_bag ended before it could be interrupted")
            proc.send_signal(signal_number)
            proc.wait(60)
        with open(log_path) as f:
            output = f.read()
        self.assertEqual(proc.returncode, 130, output[-2000:])
        self.assertIn("interrupted", output)
        self.assertIsNotNone(private_master_port(output))
        self.assert_no_private_master_left(output)
        import rosbag
        with rosbag.Bag(out) as b:  # closed and indexed: opens without a reindex
            self.assertGreater(b.get_message_count(topic_filters=["/ground_node/detections"]), 0)

    def test_6_sigint(self):
        self.interrupt(signal.SIGINT)

    def test_7_sigterm(self):
        self.interrupt(signal.SIGTERM)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--bag", required=True)
    parser.add_argument("--node-map", required=True)
    parser.add_argument("--localize-bag", required=True)
    args, rest = parser.parse_known_args()
    CONFIG.update(bag=args.bag, node_map=args.node_map, localize_bag=args.localize_bag)
    import rosunit
    rosunit.unitrun("ground_node_localization", "localize_bag_live_master", LocalizeBagBesideALiveMaster,
                    sysargs=[sys.argv[0]] + rest)


if __name__ == "__main__":
    main()
