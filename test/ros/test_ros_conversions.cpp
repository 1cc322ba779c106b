// toMono8: zero copy for mono8, conversions for the other encodings (no roscore needed).
#include <gtest/gtest.h>
#include <sensor_msgs/image_encodings.h>

#include <cstring>

#include "../../src/nodelets/ros_conversions.h"

using namespace ground_node_localization;

namespace {
sensor_msgs::ImagePtr makeImage(const std::string& encoding, int bytes_per_pixel, int width = 8, int height = 4) {
  sensor_msgs::ImagePtr image(new sensor_msgs::Image);
  image->encoding = encoding;
  image->width = width;
  image->height = height;
  image->step = width * bytes_per_pixel;
  image->data.assign(image->step * height, 0);
  return image;
}
void setMono16(sensor_msgs::Image* image, int index, uint16_t value) {
  std::memcpy(&image->data[2 * index], &value, 2);  // host byte order, as cv_bridge reads it (is_bigendian = 0)
}
}  // namespace

TEST(ToMono8, Mono8IsTheMessagesOwnBuffer) {
  sensor_msgs::ImagePtr image = makeImage(sensor_msgs::image_encodings::MONO8, 1);
  image->data[5] = 200;
  cv_bridge::CvImageConstPtr holder;
  cv::Mat mono;
  ASSERT_EQ(toMono8(image, &holder, &mono), "");
  EXPECT_EQ(mono.data, image->data.data());
  EXPECT_EQ(mono.at<uint8_t>(0, 5), 200);
}

TEST(ToMono8, TwelveBitMono16UsesTheWholeRangeAndStaysStable) {
  int bits = 8;
  sensor_msgs::ImagePtr bright = makeImage(sensor_msgs::image_encodings::MONO16, 2);
  setMono16(bright.get(), 0, 4095);
  setMono16(bright.get(), 1, 2048);
  cv_bridge::CvImageConstPtr holder;
  cv::Mat mono;
  ASSERT_EQ(toMono8(bright, &holder, &mono, &bits), "");
  EXPECT_EQ(bits, 12);
  EXPECT_EQ(mono.at<uint8_t>(0, 0), 255);
  EXPECT_NEAR(mono.at<uint8_t>(0, 1), 128, 1);
  // A darker frame of the same stream keeps the 12-bit scale: no brightness jump.
  sensor_msgs::ImagePtr dark = makeImage(sensor_msgs::image_encodings::MONO16, 2);
  setMono16(dark.get(), 0, 1000);
  ASSERT_EQ(toMono8(dark, &holder, &mono, &bits), "");
  EXPECT_EQ(bits, 12);
  EXPECT_NEAR(mono.at<uint8_t>(0, 0), 62, 1);
}

TEST(ToMono8, ColourIsConvertedAndOtherEncodingsRefused) {
  sensor_msgs::ImagePtr bgr = makeImage(sensor_msgs::image_encodings::BGR8, 3);
  bgr->data[0] = 0, bgr->data[1] = 255, bgr->data[2] = 0;  // pure green
  cv_bridge::CvImageConstPtr holder;
  cv::Mat mono;
  ASSERT_EQ(toMono8(bgr, &holder, &mono), "");
  EXPECT_NEAR(mono.at<uint8_t>(0, 0), 150, 2);  // 0.587 * 255
  sensor_msgs::ImagePtr depth = makeImage("32FC1", 4);
  EXPECT_NE(toMono8(depth, &holder, &mono).find("unsupported image encoding '32FC1'"), std::string::npos);
  sensor_msgs::ImagePtr short_buffer = makeImage(sensor_msgs::image_encodings::MONO8, 1);
  short_buffer->data.resize(3);
  EXPECT_NE(toMono8(short_buffer, &holder, &mono).find("smaller"), std::string::npos);
}
