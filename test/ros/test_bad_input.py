#!/usr/bin/env python3
"""rostest: bad input never crashes the pipeline and never fails silently.

Each case publishes crafted camera input and checks that a NodeDetection with the right reason
comes for every frame and that /diagnostics counts the refusal at ERROR level with a message
that says what to fix. The pipeline must still answer afterwards."""
import threading
import unittest

import rospy
import rostest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from ground_node_localization.msg import NodeDetection
from sensor_msgs.msg import CameraInfo, Image

WIDTH, HEIGHT = 320, 256


def camera_info(stamp, width=WIDTH, height=HEIGHT, fx=400.0):
    info = CameraInfo()
    info.header.stamp = stamp
    info.header.frame_id = "down_camera_optical"
    info.width, info.height = width, height
    info.distortion_model = "plumb_bob"
    info.D = [0.0] * 5
    info.K = [fx, 0, width / 2.0, 0, fx, height / 2.0, 0, 0, 1]
    info.R = [1, 0, 0, 0, 1, 0, 0, 0, 1]
    info.P = [fx, 0, width / 2.0, 0, 0, fx, height / 2.0, 0, 0, 0, 1, 0]
    return info


def image(stamp, encoding="mono8", width=WIDTH, height=HEIGHT, bytes_per_pixel=1):
    msg = Image()
    msg.header.stamp = stamp
    msg.header.frame_id = "down_camera_optical"
    msg.width, msg.height = width, height
    msg.encoding = encoding
    msg.step = width * bytes_per_pixel
    msg.data = bytes([128]) * (msg.step * height)  # a blank grey floor
    return msg


class BadInput(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.cond = threading.Condition()
        cls.detections = []
        cls.statuses = []
        rospy.Subscriber("ground_node/detections", NodeDetection, cls.on_detection, queue_size=100)
        rospy.Subscriber("/diagnostics", DiagnosticArray, cls.on_diagnostics, queue_size=100)
        cls.image_pub = rospy.Publisher("camera/image_raw", Image, queue_size=10)
        cls.info_pub = rospy.Publisher("camera/camera_info", CameraInfo, queue_size=10, latch=True)
        cls.stamp = rospy.Time(1000)
        # Wait until the pipeline listens to the camera (it subscribes once its chain is connected).
        deadline = rospy.Time.now() + rospy.Duration(60)
        while (cls.image_pub.get_num_connections() == 0 or cls.info_pub.get_num_connections() == 0) \
                and rospy.Time.now() < deadline:
            rospy.sleep(0.1)

    @classmethod
    def on_detection(cls, msg):
        with cls.cond:
            cls.detections.append(msg)
            cls.cond.notify_all()

    @classmethod
    def on_diagnostics(cls, msg):
        with cls.cond:
            cls.statuses.extend(msg.status)
            cls.cond.notify_all()

    def send(self, img, info=None, count=3):
        """Publishes `count` frames; returns their detections (one per frame, by stamp)."""
        stamps = []
        for _ in range(count):
            BadInput.stamp += rospy.Duration(0.1)
            img.header.stamp = BadInput.stamp
            if info is not None:
                info.header.stamp = BadInput.stamp
                self.info_pub.publish(info)
                rospy.sleep(0.05)
            self.image_pub.publish(img)
            stamps.append(BadInput.stamp)
            rospy.sleep(0.1)
        with self.cond:
            ok = self.cond.wait_for(lambda: {d.header.stamp for d in self.detections} >= set(stamps), 20.0)
            self.assertTrue(ok, "no NodeDetection for some frames: the pipeline went silent")
            return [d for d in self.detections if d.header.stamp in stamps]

    def wait_for_status(self, key, text):
        """An ERROR status of the node detector that counts `key` and whose message contains `text`."""
        def found():
            for s in self.statuses:
                values = {v.key: v.value for v in s.values}
                if s.level == DiagnosticStatus.ERROR and text in s.message and int(values.get(key, "0")) > 0:
                    return True
            return False
        with self.cond:
            self.assertTrue(self.cond.wait_for(found, 15.0), "no ERROR diagnostics with %s and '%s'" % (key, text))

    def test_0_missing_camera_info(self):
        """Images but never a camera_info: a reason per frame, then an ERROR that says what to start."""
        for _ in range(30):  # about 3 s: past the 2 s grace for a camera_info trailing the first image
            for d in self.send(image(None), None, count=1):
                self.assertEqual(d.reason, "bad_calibration")
        self.wait_for_status("refused: no_camera_info", "No camera_info received")

    def test_1_unsupported_encoding(self):
        for d in self.send(image(None, encoding="32FC1", bytes_per_pixel=4), camera_info(None)):
            self.assertFalse(d.has_node)
            self.assertEqual(d.reason, "bad_image")
        self.wait_for_status("refused: unsupported_encoding", "unsupported image encoding '32FC1'")

    def test_2_size_differs_from_camera_info(self):
        for d in self.send(image(None, width=WIDTH // 2, height=HEIGHT // 2), camera_info(None)):
            self.assertEqual(d.reason, "bad_image")
        self.wait_for_status("refused: size_mismatch", "camera_info says %d x %d" % (WIDTH, HEIGHT))

    def test_3_zero_camera_info(self):
        for d in self.send(image(None), camera_info(None, fx=0.0)):
            self.assertEqual(d.reason, "bad_calibration")
        self.wait_for_status("refused: bad_camera_info", "camera_info is not a usable calibration")

    def test_4_time_jumps_back_and_pipeline_recovers(self):
        BadInput.stamp = rospy.Time(500)  # earlier than every stamp so far: a bag loop
        for d in self.send(image(None), camera_info(None)):
            self.assertEqual(d.reason, "no_features")  # a blank floor: processed, no node
        # Supported encodings convert and are processed too.
        for d in self.send(image(None, encoding="bgr8", bytes_per_pixel=3), camera_info(None)):
            self.assertEqual(d.reason, "no_features")
        for d in self.send(image(None, encoding="mono16", bytes_per_pixel=2), camera_info(None)):
            self.assertEqual(d.reason, "no_features")


if __name__ == "__main__":
    rospy.init_node("test_bad_input")
    rostest.rosrun("ground_node_localization", "bad_input", BadInput)
