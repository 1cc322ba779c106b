// Diagnostic nodelet (the zero-copy rostest uses it; users can load it into their own manager):
// proves zero-copy inside the manager. It records the pixel buffer address of every camera image
// it receives and compares it with the addresses NodeDetector and CodeReader report for the same
// stamp (NodeRegion.image_address, CodeReading.image_address) and with the buffer of
// ground_node/image, the message CodeReader and PoseEstimator receive (in one process every
// subscriber of a topic gets the same message). With mono8 input all must be the same buffer: no
// stage copied or serialized the image. Publishes a latched verdict on zero_copy_result after
// ~frames (20) compared frames.
#include <nodelet/nodelet.h>
#include <pluginlib/class_list_macros.hpp>
#include <ros/ros.h>
#include <sensor_msgs/Image.h>
#include <std_msgs/String.h>

#include <map>
#include <mutex>
#include <sstream>

#include "ground_node_localization/CodeReading.h"
#include "ground_node_localization/NodeRegion.h"

namespace ground_node_localization {

class ImageAddressProbe : public nodelet::Nodelet {
 private:
  void onInit() override {
    ros::NodeHandle& nh = getNodeHandle();
    getPrivateNodeHandle().param("frames", frames_needed_, 20);
    result_pub_ = nh.advertise<std_msgs::String>("zero_copy_result", 1, true);
    image_sub_ = nh.subscribe("camera/image_raw", 10, &ImageAddressProbe::onImage, this);
    region_sub_ = nh.subscribe("ground_node/region", 10, &ImageAddressProbe::onRegion, this);
    forwarded_sub_ = nh.subscribe("ground_node/image", 10, &ImageAddressProbe::onForwarded, this);
    codes_sub_ = nh.subscribe("ground_node/codes", 10, &ImageAddressProbe::onCodes, this);
  }
  void onImage(const sensor_msgs::ImageConstPtr& image) {
    std::lock_guard<std::mutex> lock(mutex_);
    camera_[image->header.stamp.toNSec()] = reinterpret_cast<uint64_t>(image->data.data());
  }
  void onForwarded(const sensor_msgs::ImageConstPtr& image) {
    std::lock_guard<std::mutex> lock(mutex_);
    forwarded_[image->header.stamp.toNSec()] = reinterpret_cast<uint64_t>(image->data.data());
  }
  void onRegion(const NodeRegionConstPtr& region) {
    std::lock_guard<std::mutex> lock(mutex_);
    if (region->found) region_[region->header.stamp.toNSec()] = region->image_address;
  }
  void onCodes(const CodeReadingConstPtr& codes) {
    std::lock_guard<std::mutex> lock(mutex_);
    if (codes->image_address == 0 || done_) return;  // skipped frames read no pixels
    const uint64_t stamp = codes->header.stamp.toNSec();
    const auto cam = camera_.find(stamp), reg = region_.find(stamp), fwd = forwarded_.find(stamp);
    if (cam == camera_.end() || reg == region_.end() || fwd == forwarded_.end()) return;
    ++compared_;
    if (cam->second != reg->second || cam->second != codes->image_address || cam->second != fwd->second) {
      std::ostringstream why;
      why << "copy at stamp " << stamp << ": camera 0x" << std::hex << cam->second << ", NodeDetector 0x"
          << reg->second << ", ground_node/image 0x" << fwd->second << ", CodeReader 0x" << codes->image_address;
      failure_ = why.str();
    }
    if (compared_ >= frames_needed_ || !failure_.empty()) {
      std_msgs::String verdict;
      verdict.data = failure_.empty() ? "ok: " + std::to_string(compared_) + " frames, one buffer each" : failure_;
      result_pub_.publish(verdict);
      done_ = true;
    }
  }

  std::mutex mutex_;
  int frames_needed_ = 20, compared_ = 0;
  bool done_ = false;
  std::string failure_;
  std::map<uint64_t, uint64_t> camera_, region_, forwarded_;
  ros::Publisher result_pub_;
  ros::Subscriber image_sub_, region_sub_, forwarded_sub_, codes_sub_;
};

}  // namespace ground_node_localization

PLUGINLIB_EXPORT_CLASS(ground_node_localization::ImageAddressProbe, nodelet::Nodelet)
