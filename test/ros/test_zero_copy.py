#!/usr/bin/env python3
"""rostest: the ImageAddressProbe nodelet, in the pipeline's manager, saw one image buffer per frame."""
import unittest

import rospy
import rostest
from std_msgs.msg import String


class ZeroCopy(unittest.TestCase):
    def test_every_stage_sees_the_camera_buffer(self):
        verdict = rospy.wait_for_message("zero_copy_result", String, timeout=180)
        self.assertTrue(verdict.data.startswith("ok"), verdict.data)


if __name__ == "__main__":
    rospy.init_node("test_zero_copy")
    rostest.rosrun("ground_node_localization", "zero_copy", ZeroCopy)
