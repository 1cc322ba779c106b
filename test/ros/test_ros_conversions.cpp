// toMono8: zero copy for mono8, conversions for the other encodings (no roscore needed).
#include <gtest/gtest.h>
#include <sensor_msgs/image_encodings.h>

#include <cstring>
#include <limits>
#include <opencv2/imgcodecs.hpp>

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

// --- Issue 11: malformed images are refused before cv_bridge sees them, and toMono8 never throws ---

namespace {
std::string convert(const sensor_msgs::ImagePtr& image) {
  cv_bridge::CvImageConstPtr holder;
  cv::Mat mono;
  std::string why;
  EXPECT_NO_THROW(why = toMono8(image, &holder, &mono));
  return why;
}
}  // namespace

TEST(ToMono8, OddStepMono16IsRefusedNotThrown) {
  // cv_bridge threw "Step must be a multiple of esz1" here, which killed the nodelet manager.
  sensor_msgs::ImagePtr image = makeImage(sensor_msgs::image_encodings::MONO16, 2);
  image->step = 17;
  image->data.assign(image->step * image->height, 0);
  const std::string why = convert(image);
  EXPECT_NE(why.find("image step 17 is not a multiple of the 2 bytes per channel of mono16"), std::string::npos) << why;
  // An even padded step is fine.
  image->step = 20;
  image->data.assign(image->step * image->height, 0);
  EXPECT_EQ(convert(image), "");
}

TEST(ToMono8, PaddedColourRowsAreTaken) {
  // bgr8 rows padded to 4 bytes (641 px -> 1924 bytes) are a legal layout: only whole channels are required.
  sensor_msgs::ImagePtr image = makeImage(sensor_msgs::image_encodings::BGR8, 3, 641, 2);
  image->step = 1924;
  image->data.assign(image->step * image->height, 0);
  image->data[1924 + 1] = 255;  // second row, first pixel, green
  cv_bridge::CvImageConstPtr holder;
  cv::Mat mono;
  ASSERT_EQ(toMono8(image, &holder, &mono), "");
  EXPECT_NEAR(mono.at<uint8_t>(1, 0), 150, 2);
}

TEST(ToMono8, BufferSizeMustBeStepTimesHeight) {
  sensor_msgs::ImagePtr short_buffer = makeImage(sensor_msgs::image_encodings::MONO8, 1);
  short_buffer->data.resize(31);
  EXPECT_NE(convert(short_buffer).find("image buffer smaller than step x height (31 < 32 bytes)"), std::string::npos);
  sensor_msgs::ImagePtr long_buffer = makeImage(sensor_msgs::image_encodings::MONO8, 1);
  long_buffer->data.resize(33);
  EXPECT_NE(convert(long_buffer).find("is not step x height"), std::string::npos);
  sensor_msgs::ImagePtr short_step = makeImage(sensor_msgs::image_encodings::RGB8, 3);
  short_step->step = 23;
  short_step->data.assign(23 * 4, 0);
  EXPECT_NE(convert(short_step).find("image step 23 is smaller than width x bytes per pixel (24)"), std::string::npos);
  sensor_msgs::ImagePtr empty = makeImage(sensor_msgs::image_encodings::MONO8, 1);
  empty->data.clear();
  EXPECT_NE(convert(empty).find("smaller"), std::string::npos);
}

TEST(ToMono8, EmptyAndHugeHeadersAreRefused) {
  sensor_msgs::ImagePtr zero_width = makeImage(sensor_msgs::image_encodings::MONO8, 1, 0, 4);
  EXPECT_NE(convert(zero_width).find("empty image (0 x 4)"), std::string::npos);
  sensor_msgs::ImagePtr zero_height = makeImage(sensor_msgs::image_encodings::MONO8, 1, 8, 0);
  EXPECT_NE(convert(zero_height).find("empty image (8 x 0)"), std::string::npos);
  // A 20000 x 20000 header over a tiny buffer: refused by its size, nothing allocated or read.
  sensor_msgs::ImagePtr huge = makeImage(sensor_msgs::image_encodings::MONO16, 2);
  huge->width = 20000;
  huge->height = 20000;
  huge->step = 40000;
  EXPECT_NE(convert(huge).find("image size 20000 x 20000 exceeds the limit of 16384 px a side"), std::string::npos);
  // Headers whose step x height overflows 32 bits.
  sensor_msgs::ImagePtr wrap = makeImage(sensor_msgs::image_encodings::BGRA8, 4);
  wrap->width = 16384;
  wrap->height = 3000;
  wrap->step = 0xFFFFFFFFu;
  EXPECT_NE(convert(wrap), "");
  sensor_msgs::ImagePtr max = makeImage(sensor_msgs::image_encodings::MONO8, 1);
  max->width = 0xFFFFFFFFu;
  max->step = 0xFFFFFFFFu;
  EXPECT_NE(convert(max).find("exceeds"), std::string::npos);
}

TEST(ToMono8, UnsupportedEncodingsAreRefused) {
  for (const char* encoding : {"bayer_rggb8", "32FC1", "", "16UC1", "yuv422"}) {
    sensor_msgs::ImagePtr image = makeImage(encoding, 1);
    EXPECT_NE(convert(image).find(std::string("unsupported image encoding '") + encoding + "'"), std::string::npos)
        << encoding;
  }
  cv_bridge::CvImageConstPtr holder;
  cv::Mat mono;
  EXPECT_EQ(toMono8(sensor_msgs::ImageConstPtr(), &holder, &mono), "no image");
}

namespace {
sensor_msgs::CameraInfo cameraInfo(uint32_t width, uint32_t height, double f) {
  sensor_msgs::CameraInfo info;
  info.width = width;
  info.height = height;
  info.distortion_model = "plumb_bob";
  info.D = {0, 0, 0, 0, 0};
  info.K = {f, 0, width / 2.0, 0, f, height / 2.0, 0, 0, 1};
  info.R = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  return info;
}
}  // namespace

TEST(CameraModelCacheTest, RefusesAbsurdCalibrationsWithTheReason) {
  CameraModelCache cache;
  std::string error;
  EXPECT_NE(cache.update(cameraInfo(1280, 1024, 2400), &error), nullptr) << error;
  EXPECT_NE(cache.update(cameraInfo(1920, 1080, 1800), &error), nullptr) << error;
  EXPECT_NE(cache.update(cameraInfo(640, 512, 500), &error), nullptr) << error;
  sensor_msgs::CameraInfo identity = cameraInfo(1280, 1024, 1);
  identity.K = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  EXPECT_EQ(cache.update(identity, &error), nullptr);
  EXPECT_NE(error.find("focal length fx = 1, fy = 1 px is implausible"), std::string::npos) << error;
  EXPECT_EQ(cache.update(cameraInfo(1280, 1024, 1e6), &error), nullptr);
  EXPECT_NE(error.find("implausible"), std::string::npos) << error;
  // uint32 sizes over INT_MAX saturate instead of wrapping, and are refused by their size.
  EXPECT_EQ(cache.update(cameraInfo(0xFFFFFFFFu, 1024, 2400), &error), nullptr);
  EXPECT_NE(error.find("exceeds the limit"), std::string::npos) << error;
  sensor_msgs::CameraInfo wild = cameraInfo(1280, 1024, 2400);
  wild.D = {1e9, 0, 0, 0, 0};
  EXPECT_EQ(cache.update(wild, &error), nullptr);
  EXPECT_NE(error.find("distortion coefficient"), std::string::npos) << error;
  EXPECT_EQ(cache.update(wild, nullptr), nullptr);  // no error string wanted: no crash
}

// fuzz_ros_image found it: cv_bridge returns a big-endian mono16 frame as two 8-bit channels,
// which went on as a 2-channel "mono8" image. The values are read in the message's byte order.
TEST(ToMono8, BigEndianMono16IsReadInItsByteOrder) {
  int bits = 8;
  sensor_msgs::ImagePtr image = makeImage(sensor_msgs::image_encodings::MONO16, 2);
  image->is_bigendian = 1;
  image->data[0] = 0x0f, image->data[1] = 0xff;  // 4095
  image->data[2] = 0x08, image->data[3] = 0x00;  // 2048
  cv_bridge::CvImageConstPtr holder;
  cv::Mat mono;
  ASSERT_EQ(toMono8(image, &holder, &mono, &bits), "");
  ASSERT_EQ(mono.type(), CV_8UC1);
  ASSERT_EQ(mono.cols, 8);
  EXPECT_EQ(bits, 12);
  EXPECT_EQ(mono.at<uint8_t>(0, 0), 255);
  EXPECT_NEAR(mono.at<uint8_t>(0, 1), 128, 1);
  // Padded rows of the other byte order too.
  image->step = 20;
  image->data.assign(20 * 4, 0);
  image->data[20 * 3 + 14] = 0x0f, image->data[20 * 3 + 15] = 0xff;  // row 3, pixel 7
  ASSERT_EQ(toMono8(image, &holder, &mono, &bits), "");
  EXPECT_EQ(mono.at<uint8_t>(3, 7), 255);
  EXPECT_EQ(mono.at<uint8_t>(0, 0), 0);
}

// --- Issue 12: sensor_msgs/CompressedImage (JPEG, PNG) decoded to the pipeline's mono8 frame ---

namespace {
// A frame with structure (a gradient and a bright square), so that a JPEG of it is not trivially exact.
cv::Mat testFrame(int width = 64, int height = 48) {
  cv::Mat frame(height, width, CV_8UC1);
  for (int r = 0; r < height; ++r)
    for (int c = 0; c < width; ++c) frame.at<uint8_t>(r, c) = static_cast<uint8_t>((r * 3 + c * 2) % 200);
  frame(cv::Rect(10, 10, 16, 16)).setTo(250);
  return frame;
}
sensor_msgs::CompressedImage compress(const cv::Mat& image, const std::string& extension, const std::string& format,
                                      std::vector<int> params = {}) {
  sensor_msgs::CompressedImage msg;
  msg.header.stamp = ros::Time(1700000000, 123);
  msg.header.frame_id = "down_camera_optical";
  msg.format = format;
  EXPECT_TRUE(cv::imencode(extension, image, msg.data, params));
  return msg;
}
std::string decode(const sensor_msgs::CompressedImage& msg, cv::Mat* mono = nullptr, int* bits = nullptr) {
  cv::Mat local;
  std::string why;
  EXPECT_NO_THROW(why = decodeCompressedToMono8(msg, mono ? mono : &local, bits));
  return why;
}
}  // namespace

TEST(Compressed, PngMono8IsExact) {
  const cv::Mat frame = testFrame();
  cv::Mat mono;
  ASSERT_EQ(decode(compress(frame, ".png", "mono8; png compressed mono8"), &mono), "");
  ASSERT_EQ(mono.type(), CV_8UC1);
  EXPECT_EQ(cv::norm(mono, frame, cv::NORM_INF), 0.0);
}

TEST(Compressed, JpegMonoAndColourDecodeToGrey) {
  const cv::Mat frame = testFrame();
  cv::Mat mono;
  ASSERT_EQ(decode(compress(frame, ".jpg", "jpeg", {cv::IMWRITE_JPEG_QUALITY, 95}), &mono), "");
  ASSERT_EQ(mono.type(), CV_8UC1);
  ASSERT_EQ(mono.size(), frame.size());
  EXPECT_LT(cv::norm(mono, frame, cv::NORM_L1) / frame.total(), 3.0);  // mean |difference| < 3 DN at quality 95
  cv::Mat colour;  // pure green on the same structure: grey 0.587 * 255 = 150 where the frame is 255
  cv::Mat planes[3] = {cv::Mat::zeros(frame.size(), CV_8UC1), cv::Mat(frame.size(), CV_8UC1, cv::Scalar(255)),
                       cv::Mat::zeros(frame.size(), CV_8UC1)};
  cv::merge(planes, 3, colour);
  ASSERT_EQ(decode(compress(colour, ".jpg", "bgr8; jpeg compressed bgr8", {cv::IMWRITE_JPEG_QUALITY, 95}), &mono), "");
  ASSERT_EQ(mono.type(), CV_8UC1);
  EXPECT_NEAR(mono.at<uint8_t>(20, 30), 150, 4);
  ASSERT_EQ(decode(compress(colour, ".png", "bgr8; png compressed bgr8"), &mono), "");
  EXPECT_NEAR(mono.at<uint8_t>(20, 30), 150, 1);
}

TEST(Compressed, SixteenBitPngIsScaledAsMono16) {
  cv::Mat frame(8, 8, CV_16UC1, cv::Scalar(0));
  frame.at<uint16_t>(0, 0) = 4095;  // a 12-bit sensor
  frame.at<uint16_t>(0, 1) = 2048;
  int bits = 8;
  cv::Mat mono;
  ASSERT_EQ(decode(compress(frame, ".png", "mono16; png compressed mono16"), &mono, &bits), "");
  EXPECT_EQ(bits, 12);
  EXPECT_EQ(mono.at<uint8_t>(0, 0), 255);
  EXPECT_NEAR(mono.at<uint8_t>(0, 1), 128, 1);
}

TEST(Compressed, AsImageMessageKeepsTheHeader) {
  const cv::Mat frame = testFrame(40, 30);
  const sensor_msgs::CompressedImage msg = compress(frame, ".png", "png");
  std::string error = "not set";
  const sensor_msgs::ImagePtr image = compressedToMono8Image(msg, &error);
  ASSERT_TRUE(image) << error;
  EXPECT_EQ(error, "");
  EXPECT_EQ(image->header.stamp, msg.header.stamp);
  EXPECT_EQ(image->header.frame_id, "down_camera_optical");
  EXPECT_EQ(image->encoding, "mono8");
  EXPECT_EQ(image->width, 40u);
  EXPECT_EQ(image->height, 30u);
  EXPECT_EQ(image->step, 40u);
  ASSERT_EQ(image->data.size(), 40u * 30u);
  EXPECT_EQ(std::memcmp(image->data.data(), frame.data, frame.total()), 0);
  // The raw path takes it as it takes a camera's mono8 image: zero copy from here on.
  cv_bridge::CvImageConstPtr holder;
  cv::Mat mono;
  ASSERT_EQ(toMono8(image, &holder, &mono), "");
  EXPECT_EQ(mono.data, image->data.data());
}

TEST(Compressed, CorruptDataIsRefusedWithAReason) {
  const cv::Mat frame = testFrame();
  sensor_msgs::CompressedImage empty;
  EXPECT_NE(decode(empty).find("empty compressed image"), std::string::npos);
  sensor_msgs::CompressedImage noise;
  noise.format = "jpeg";
  noise.data.assign(500, 0x5a);
  EXPECT_NE(decode(noise).find("neither JPEG nor PNG"), std::string::npos) << decode(noise);

  sensor_msgs::CompressedImage jpeg = compress(frame, ".jpg", "jpeg");
  sensor_msgs::CompressedImage truncated = jpeg;
  truncated.data.resize(jpeg.data.size() / 2);
  EXPECT_NE(decode(truncated).find("truncated"), std::string::npos) << decode(truncated);
  truncated.data.resize(40);  // inside the headers
  EXPECT_NE(decode(truncated).find("JPEG"), std::string::npos) << decode(truncated);

  sensor_msgs::CompressedImage png = compress(frame, ".png", "png");
  truncated = png;
  truncated.data.resize(png.data.size() / 2);
  EXPECT_NE(decode(truncated).find("does not decode"), std::string::npos) << decode(truncated);
  truncated.data.resize(20);
  EXPECT_NE(decode(truncated).find("no IHDR"), std::string::npos) << decode(truncated);

  // A header claiming a huge frame is refused before anything is allocated.
  sensor_msgs::CompressedImage huge = png;
  huge.data[16] = huge.data[17] = 0x7f;  // width 2^31-ish
  EXPECT_NE(decode(huge).find("over the limit"), std::string::npos) << decode(huge);
  huge = png;
  huge.data[16] = huge.data[17] = huge.data[18] = huge.data[19] = 0;  // width 0
  EXPECT_NE(decode(huge).find("empty or over the limit"), std::string::npos) << decode(huge);

  sensor_msgs::CompressedImage depth = png;
  depth.format = "16UC1; compressedDepth png";
  EXPECT_NE(decode(depth).find("compressedDepth"), std::string::npos);
  std::string error;
  EXPECT_FALSE(compressedToMono8Image(depth, &error));
  EXPECT_NE(error.find("compressedDepth"), std::string::npos);
}

// Flipped bytes anywhere in a JPEG or a PNG: a reason or a frame of the header's size, never a throw.
TEST(Compressed, FlippedBytesNeverThrow) {
  const cv::Mat frame = testFrame();
  for (const std::string extension : {".jpg", ".png"}) {
    const sensor_msgs::CompressedImage good = compress(frame, extension, "");
    for (std::size_t i = 0; i < good.data.size(); i += 7) {
      sensor_msgs::CompressedImage bad = good;
      bad.data[i] ^= 0xa5;
      cv::Mat mono;
      const std::string why = decode(bad, &mono);
      if (why.empty()) {
        EXPECT_EQ(mono.type(), CV_8UC1) << extension << " byte " << i;
      } else {
        EXPECT_TRUE(mono.empty()) << extension << " byte " << i;
      }
    }
  }
}

TEST(Compressed, BaseImageTopic) {
  EXPECT_EQ(baseImageTopic("/camera/image_raw/compressed"), "/camera/image_raw");
  EXPECT_EQ(baseImageTopic("/camera/image_raw"), "/camera/image_raw");
  EXPECT_EQ(baseImageTopic("/compressed"), "/compressed");
}

// A verified (labelled) partial grid crosses CodeReader -> PoseEstimator with its cell mask and the
// fewest cells its pose may come from; a searched grid is whole whatever the message's mask says.
TEST(GridMsg, LabelledPartialGridRoundTrips) {
  NodeGrid grid;
  grid.found = true;
  grid.labelled = true;
  grid.min_cells = 5;
  for (int k = 0; k < 9; ++k) {
    grid.lattice_px[k] = cv::Point2f(100.0f + 10.0f * k, 50.0f + 3.0f * k);
    grid.cell_found[k] = k % 3 != 2;  // the right column cut by the border
  }
  CodeReading msg;
  fillGridMsg(grid, &msg);
  const NodeGrid back = gridFromMsg(msg);
  EXPECT_TRUE(back.labelled);
  EXPECT_EQ(back.min_cells, 5);
  EXPECT_EQ(back.cellsFound(), 6);
  for (int k = 0; k < 9; ++k) {
    EXPECT_EQ(back.cell_found[k], grid.cell_found[k]) << k;
    EXPECT_FLOAT_EQ(back.lattice_px[k].x, grid.lattice_px[k].x) << k;
  }
  msg.grid_labelled = false;
  const NodeGrid searched = gridFromMsg(msg);
  EXPECT_EQ(searched.cellsFound(), 9);
  EXPECT_EQ(searched.min_cells, 9);
}

// Codes matched against the map (CodeMatcher) travel CodeReader -> PoseEstimator marked as such, with
// the matcher's decision beside them.
TEST(RosConversions, MatchedCodesKeepTheirMark) {
  CodeReadResult result;
  result.attempted = true;
  DecodedCode decoded;
  decoded.payload = "123451";
  decoded.accepted = true;
  decoded.node_id = 12345;
  decoded.cell = 1;
  DecodedCode matched = decoded;
  matched.payload = "123452";
  matched.cell = 2;
  matched.matched = true;
  result.codes = {decoded, matched};
  result.node_id = 12345;
  result.match.attempted = true;
  result.match.matched = true;
  result.match.detail = "node 12345 turn 0 over 777 turn 0: log-likelihood ratio 500";
  CodeReading msg;
  fillCodeReadingMsg(result, &msg);
  EXPECT_EQ(msg.match_detail, result.match.detail);
  ASSERT_EQ(msg.codes.size(), 2u);
  EXPECT_FALSE(msg.codes[0].matched);
  EXPECT_TRUE(msg.codes[1].matched);
  const CodeReadResult back = codesFromMsg(msg);
  ASSERT_EQ(back.codes.size(), 2u);
  EXPECT_FALSE(back.codes[0].matched);
  EXPECT_TRUE(back.codes[1].matched);
  EXPECT_EQ(back.codes[1].payload, "123452");
  EXPECT_EQ(back.node_id, 12345);
  // Not run: no detail in the message.
  CodeReadResult plain;
  CodeReading plain_msg;
  fillCodeReadingMsg(plain, &plain_msg);
  EXPECT_TRUE(plain_msg.match_detail.empty());
}

// The smeared-sticker fit: the predicted corners and pose travel NodeDetector -> CodeReader in the region,
// the fit's grid (its pixel sigma and the tilt it keeps) CodeReader -> PoseEstimator; a pose that is not
// finite or not a unit quaternion leaves none (the fix then has no tilt to hold), and corners that are
// not finite refuse the prediction.
TEST(GridMsg, SmearedFitsPredictionAndGridRoundTrip) {
  PredictedNode node;
  node.node_id = 42;
  for (int k = 0; k < 9; ++k) node.cells_px[k] = cv::Point2f(300.0f + 20.0f * (k % 3), 200.0f + 20.0f * (k / 3));
  for (int i = 0; i < 4; ++i) node.corners_px[i] = cv::Point2f(280.0f + 80.0f * (i == 1 || i == 2), 180.0f + 80.0f * (i >= 2));
  node.code_px = 10.0;
  node.centre_covariance = cv::Matx22d(4, 0, 0, 4);
  node.window = cv::Rect(250, 150, 140, 140);
  node.blur_px = cv::Vec2d(30.0, -4.0);
  node.node_in_camera = Pose::fromRvecTvec(cv::Vec3d(3.0, 0.1, -0.2), cv::Vec3d(0.05, -0.1, 1.2));
  node.tilt_sigma_rad = 0.006;
  TrackerParams params;
  NodeRegion region;
  region.found = true;
  fillPredictionMsg(node, params, &region);
  GridPrediction prediction;
  PredictedNode gate;
  TrackerParams gate_params;
  ASSERT_TRUE(predictionFromMsg(region, &prediction, &gate, &gate_params));
  for (int i = 0; i < 4; ++i) EXPECT_FLOAT_EQ(prediction.corners_px[i].x, node.corners_px[i].x) << i;
  EXPECT_NEAR(prediction.tilt_sigma_rad, 0.006, 1e-7);
  EXPECT_LT(cv::norm(prediction.node_in_camera.translation - node.node_in_camera.translation), 1e-9);
  EXPECT_LT(node.node_in_camera.angleTo(prediction.node_in_camera), 1e-6);
  NodeRegion broken_pose = region;
  broken_pose.predicted_node_in_camera.orientation.w = 7.0;
  ASSERT_TRUE(predictionFromMsg(broken_pose, &prediction, &gate, &gate_params));
  EXPECT_EQ(prediction.tilt_sigma_rad, 0.0) << "a pose with a quaternion that is not unit is no pose";
  NodeRegion broken_corners = region;
  broken_corners.predicted_corners_px[3] = std::numeric_limits<float>::quiet_NaN();
  EXPECT_FALSE(predictionFromMsg(broken_corners, &prediction, &gate, &gate_params));

  NodeGrid grid;
  grid.found = grid.labelled = grid.by_blur_model = true;
  grid.pixel_sigma_px = 0.25;
  grid.smear_factor = 1.7;
  grid.prior_node_in_camera = node.node_in_camera;
  grid.prior_tilt_sigma_rad = 0.006;
  CodeReading reading;
  fillGridMsg(grid, &reading);
  NodeGrid back = gridFromMsg(reading);
  EXPECT_TRUE(back.by_blur_model);
  EXPECT_NEAR(back.pixel_sigma_px, 0.25, 1e-7);
  EXPECT_NEAR(back.smear_factor, 1.7, 1e-6);
  EXPECT_NEAR(back.prior_tilt_sigma_rad, 0.006, 1e-7);
  EXPECT_LT(node.node_in_camera.angleTo(back.prior_node_in_camera), 1e-6);
  reading.grid_prior_node_in_camera.position.z = std::numeric_limits<double>::infinity();
  back = gridFromMsg(reading);
  EXPECT_EQ(back.prior_tilt_sigma_rad, 0.0) << "a pose that is not finite is no pose";
  reading.grid_smear_factor = std::numeric_limits<float>::quiet_NaN();
  EXPECT_EQ(gridFromMsg(reading).smear_factor, 0.0) << "a smear that is not finite measures no exposure";
  reading.grid_labelled = false;
  EXPECT_FALSE(gridFromMsg(reading).by_blur_model) << "only a verified (labelled) grid is a smeared fit";
}

// Several nodes in view: the other predicted nodes travel NodeDetector -> CodeReader in the region, their
// verified grids CodeReader -> PoseEstimator in the code reading, unchanged; arrays of the wrong length
// or a value that is not finite are refused with the reason, and nothing of them is used.
TEST(JointNodes, PredictionsAndGridsRoundTripAndMalformedOnesAreRefused) {
  TrackPrediction prediction;
  prediction.valid = true;
  prediction.target = 0;
  for (int n = 0; n < 3; ++n) {
    PredictedNode node;
    node.node_id = 100 + n;
    for (int k = 0; k < 9; ++k) node.cells_px[k] = cv::Point2f(200.0f * n + 10.0f * k, 300.0f + k);
    node.centre_px = node.cells_px[4];
    node.code_px = 20.0 + n;
    node.centre_covariance = cv::Matx22d(4.0 + n, 0.5, 0.5, 9.0);
    node.window = cv::Rect(200 * n - 5, 290, 120, 40 + n);
    node.blur_px = cv::Vec2d(1.5, -0.5 * n);
    prediction.nodes.push_back(node);
  }
  TrackerParams params;
  NodeRegion region;
  region.min_cells = 6;
  fillJointPredictionsMsg(prediction, {1, 2}, params, &region);
  std::vector<JointPrediction> joint;
  std::string error;
  ASSERT_TRUE(jointPredictionsFromMsg(region, &joint, &error)) << error;
  ASSERT_EQ(joint.size(), 2u);
  for (std::size_t i = 0; i < 2; ++i) {
    const PredictedNode& node = prediction.nodes[i + 1];
    const GridPrediction expected = gridPredictionOf(node, params);
    EXPECT_EQ(joint[i].gate.node_id, node.node_id);
    EXPECT_EQ(joint[i].grid.window, node.window);
    EXPECT_EQ(joint[i].grid.min_cells, 6);
    EXPECT_FLOAT_EQ(static_cast<float>(joint[i].grid.code_px), static_cast<float>(node.code_px));
    EXPECT_NEAR(joint[i].grid.centre_sigma_px, expected.centre_sigma_px, 1e-5);
    EXPECT_NEAR(joint[i].grid.search_radius_px, expected.search_radius_px, 1e-4);
    EXPECT_NEAR(joint[i].grid.blur_px[1], node.blur_px[1], 1e-6);
    EXPECT_NEAR(joint[i].gate.centre_covariance(0, 0), node.centre_covariance(0, 0), 1e-6);
    for (int k = 0; k < 9; ++k) EXPECT_EQ(joint[i].grid.cells_px[k], node.cells_px[k]);
  }
  NodeRegion short_region = region;
  short_region.joint_window.pop_back();
  EXPECT_FALSE(jointPredictionsFromMsg(short_region, &joint, &error));
  EXPECT_TRUE(joint.empty());
  EXPECT_NE(error.find("length"), std::string::npos) << error;
  NodeRegion nan_region = region;
  nan_region.joint_cells_px[5] = std::numeric_limits<float>::quiet_NaN();
  EXPECT_FALSE(jointPredictionsFromMsg(nan_region, &joint, &error));
  EXPECT_NE(error.find("finite"), std::string::npos) << error;

  std::vector<OtherNodeGrid> grids(2);
  for (std::size_t i = 0; i < 2; ++i) {
    grids[i].node_id = 101 + static_cast<long long>(i);
    grids[i].grid.found = grids[i].grid.labelled = true;
    for (int k = 0; k < 9; ++k) grids[i].grid.lattice_px[k] = cv::Point2f(5.0f * k + i, 7.0f * k);
    grids[i].grid.cell_found[3] = i == 0;
  }
  CodeReading reading;
  reading.region.min_cells = 6;
  fillJointGridsMsg(grids, &reading);
  std::vector<OtherNodeGrid> back;
  ASSERT_TRUE(jointGridsFromMsg(reading, &back, &error)) << error;
  ASSERT_EQ(back.size(), 2u);
  for (std::size_t i = 0; i < 2; ++i) {
    EXPECT_EQ(back[i].node_id, grids[i].node_id);
    EXPECT_TRUE(back[i].grid.found && back[i].grid.labelled);
    EXPECT_EQ(back[i].grid.min_cells, 6);
    EXPECT_EQ(back[i].grid.cell_found, grids[i].grid.cell_found);
    for (int k = 0; k < 9; ++k) EXPECT_EQ(back[i].grid.lattice_px[k], grids[i].grid.lattice_px[k]);
  }
  CodeReading bad = reading;
  bad.joint_cell_found.push_back(true);
  EXPECT_FALSE(jointGridsFromMsg(bad, &back, &error));
  EXPECT_TRUE(back.empty());
  bad = reading;
  bad.joint_lattice_px[0] = std::numeric_limits<float>::infinity();
  EXPECT_FALSE(jointGridsFromMsg(bad, &back, &error));
}

// The tracking state with the last fix's camera goes through the message unchanged; a broken camera
// anchor (not finite, a quaternion that is not unit, a negative variance) refuses the whole state.
TEST(TrackingStateMsg, CameraAnchorRoundTripsAndBrokenOnesAreRefused) {
  TrackState state;
  state.trusted = true;
  state.anchor_stamp_s = 12.5;
  state.anchor_base_in_map = {1.0, 2.0, 0.3};
  state.anchor_covariance = cv::Matx33d::diag({1e-5, 2e-5, 3e-6});
  state.camera_anchor = true;
  state.camera_anchor_node_id = 4242;
  state.camera_anchor_stamp_s = 12.5;
  state.camera_anchor_in_map = Pose::fromRvecTvec({2.9, 0.1, -0.2}, {1.1, 2.2, 0.9});
  for (int i = 0; i < 6; ++i)
    for (int j = 0; j < 6; ++j) state.camera_anchor_covariance(i, j) = i == j ? 1e-6 * (i + 1) : 1e-8 * (i + j);
  state.camera_anchor_base_in_odom = Pose::fromRvecTvec({0.01, -0.02, 1.4}, {-3.0, 4.0, 1.05});
  state.mount_position_sigma_m = 0.004;
  state.mount_rotation_sigma_rad = 0.006;
  state.measured_exposure_s = 0.0093;
  state.start_unconfirmed = true;
  TrackingState msg;
  fillTrackingStateMsg(state, &msg);
  TrackState back;
  std::string error;
  ASSERT_TRUE(trackStateFromMsg(msg, &back, &error)) << error;
  EXPECT_TRUE(back.camera_anchor);
  EXPECT_EQ(back.camera_anchor_node_id, 4242);
  EXPECT_DOUBLE_EQ(back.camera_anchor_stamp_s, 12.5);
  for (const auto& pair : {std::make_pair(state.camera_anchor_in_map, back.camera_anchor_in_map),
                           std::make_pair(state.camera_anchor_base_in_odom, back.camera_anchor_base_in_odom)}) {
    EXPECT_LT(cv::norm(pair.first.translation - pair.second.translation), 1e-12);
    EXPECT_LT(pair.first.angleTo(pair.second), 1e-9);
  }
  for (int i = 0; i < 36; ++i)
    EXPECT_DOUBLE_EQ(back.camera_anchor_covariance(i / 6, i % 6), state.camera_anchor_covariance(i / 6, i % 6));
  EXPECT_DOUBLE_EQ(back.mount_position_sigma_m, 0.004);
  EXPECT_DOUBLE_EQ(back.mount_rotation_sigma_rad, 0.006);
  EXPECT_DOUBLE_EQ(back.measured_exposure_s, 0.0093);
  EXPECT_TRUE(back.start_unconfirmed);

  TrackingState broken = msg;
  broken.camera_anchor_in_map.position.y = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(trackStateFromMsg(broken, &back, &error));
  EXPECT_NE(error.find("camera anchor"), std::string::npos) << error;
  broken = msg;
  broken.camera_anchor_base_in_odom.orientation.w *= 2.0;
  EXPECT_FALSE(trackStateFromMsg(broken, &back, &error));
  EXPECT_NE(error.find("unit"), std::string::npos) << error;
  broken = msg;
  broken.camera_anchor_covariance[14] = -1e-6;
  EXPECT_FALSE(trackStateFromMsg(broken, &back, &error));
  broken = msg;
  broken.mount_rotation_sigma = -0.1;
  EXPECT_FALSE(trackStateFromMsg(broken, &back, &error));
  broken = msg;
  broken.measured_exposure_s = std::numeric_limits<double>::infinity();
  EXPECT_FALSE(trackStateFromMsg(broken, &back, &error));
  broken = msg;
  broken.measured_exposure_s = -1.0;  // none measured: exposure_s stays in use
  ASSERT_TRUE(trackStateFromMsg(broken, &back, &error)) << error;
  EXPECT_EQ(back.measured_exposure_s, 0.0);
  // Without the flag the anchor's fields are not read (an older publisher leaves them zero).
  broken = msg;
  broken.camera_anchor = false;
  broken.camera_anchor_in_map.orientation.w = 0.0;
  ASSERT_TRUE(trackStateFromMsg(broken, &back, &error)) << error;
  EXPECT_FALSE(back.camera_anchor);
}
