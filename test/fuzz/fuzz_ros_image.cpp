// fuzz_ros_image: the ROS input conversions of the nodelets (toMono8, CameraModelCache) on Image
// and CameraInfo messages built from the fuzz bytes: any encoding, size (also 0 and huge), step,
// buffer length and byte order; any calibration numbers. toMono8 must refuse or convert without
// throwing, and what it returns must be a mono8 image of the header's size whose every pixel lies
// inside its buffer (checked here: OpenCV and cv_bridge are not instrumented, this harness is).
#include <cmath>
#include <vector>

#include "fuzz_support.h"
#include "../../src/nodelets/ros_conversions.h"

namespace gnl_fuzz {

using namespace ground_node_localization;

namespace {

struct EncodingCase {
  const char* name;
  unsigned bytes_per_pixel;
};
// Supported first, then refused ones (with their real pixel sizes, so that the layout is right
// and only the encoding is wrong).
const EncodingCase kEncodings[] = {{"mono8", 1},       {"mono16", 2}, {"bgr8", 3},   {"rgb8", 3},
                                   {"bgra8", 4},       {"rgba8", 4},  {"bayer_rggb8", 1}, {"32FC1", 4},
                                   {"16UC1", 2},       {"yuv422", 2}, {"", 1},       {"8UC3", 3},
                                   {"bgr16", 6},       {"mono8 ", 1}, {"rgba16", 8}, {"64FC1", 8}};
constexpr std::size_t kMaxBufferBytes = 256u << 10;  // bounds the work per input (95 x 95 x 8 bytes fit)

uint32_t sizeField(ByteReader& in, bool huge) { return huge ? in.u32() : in.u8() % 96; }

sensor_msgs::CameraInfo cameraInfo(ByteReader& in, uint32_t image_width, uint32_t image_height) {
  sensor_msgs::CameraInfo info;
  const uint8_t flags = in.u8();
  info.width = (flags & 1) ? in.u32() : image_width;
  info.height = (flags & 2) ? in.u32() : image_height;
  static const char* kModels[] = {"plumb_bob", "rational_polynomial", "equidistant", ""};
  info.distortion_model = kModels[(flags >> 2) & 3];
  const int d_count = in.u8() % 12;
  for (int i = 0; i < d_count; ++i) info.D.push_back((flags & 16) ? in.f64() : (static_cast<int8_t>(in.u8()) / 200.0));
  if (flags & 32) {
    for (double& k : info.K) k = in.f64();
  } else {
    // Plausible-looking: f from 1 to 65535 px, principal point anywhere near the image.
    const double f = 1 + in.u16();
    info.K = {f, 0, static_cast<double>(in.u16() % 4096), 0, f * (0.5 + in.u8() / 255.0),
              static_cast<double>(in.u16() % 4096), 0, 0, 1};
  }
  const uint8_t r_mode = in.u8() % 3;
  if (r_mode == 0) info.R = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  if (r_mode == 2)
    for (double& r : info.R) r = in.f64();
  if (flags & 64)
    for (double& p : info.P) p = in.f64();
  return info;
}

void checkConverted(const sensor_msgs::Image& image, const cv::Mat& mono) {
  GNL_FUZZ_CHECK(mono.type() == CV_8UC1, std::to_string(mono.type()));
  GNL_FUZZ_CHECK(static_cast<uint32_t>(mono.cols) == image.width && static_cast<uint32_t>(mono.rows) == image.height,
                 std::to_string(mono.cols) + " x " + std::to_string(mono.rows));
  // Every pixel is read here, in instrumented code: ASan sees a view past the message's buffer.
  unsigned sum = 0;
  for (int r = 0; r < mono.rows; ++r) {
    const uint8_t* row = mono.ptr<uint8_t>(r);
    for (int c = 0; c < mono.cols; ++c) sum += row[c];
  }
  volatile unsigned sink = sum;
  (void)sink;
}

}  // namespace

int fuzzRosImage(const uint8_t* data, std::size_t size) {
  ByteReader in(data, size);
  const EncodingCase& encoding = kEncodings[in.u8() % (sizeof(kEncodings) / sizeof(kEncodings[0]))];
  const uint8_t flags = in.u8();
  sensor_msgs::ImagePtr image(new sensor_msgs::Image);
  image->encoding = encoding.name;
  image->width = sizeField(in, flags & 1);
  image->height = sizeField(in, flags & 2);
  image->is_bigendian = (flags & 8) ? 1 : 0;
  if (flags & 4) {
    image->step = in.u32();
  } else {
    image->step = image->width * encoding.bytes_per_pixel + in.u8() % 8;  // padded rows, odd padding too
  }
  const uint64_t expected = static_cast<uint64_t>(image->step) * image->height;
  int64_t buffer = static_cast<int64_t>(std::min<uint64_t>(expected, kMaxBufferBytes));
  if (flags & 16) buffer += static_cast<int8_t>(in.u8());  // a byte short or long
  buffer = std::max<int64_t>(0, std::min<int64_t>(buffer, kMaxBufferBytes));
  const sensor_msgs::CameraInfo info = cameraInfo(in, image->width, image->height);
  image->data.resize(static_cast<std::size_t>(buffer));
  // Pixels: the rest of the input, repeated.
  const std::size_t n = in.remaining();
  const uint8_t* rest = in.rest();
  for (std::size_t i = 0; n > 0 && i < image->data.size(); ++i) image->data[i] = rest[i % n];

  cv_bridge::CvImageConstPtr holder;
  cv::Mat mono;
  int bits = (flags & 32) ? 8 : 12;
  const std::string why = toMono8(image, &holder, &mono, (flags & 64) ? nullptr : &bits);
  if (why.empty()) {
    checkConverted(*image, mono);
    GNL_FUZZ_CHECK(bits >= 8 && bits <= 16, std::to_string(bits));
    // A second frame of the same stream (mono16: the bit depth only grows).
    const int before = bits;
    const std::string again = toMono8(image, &holder, &mono, &bits);
    GNL_FUZZ_CHECK(again.empty(), again);
    GNL_FUZZ_CHECK(bits >= before || image->encoding != "mono16", "");
    checkConverted(*image, mono);
  }

  CameraModelCache cache;
  std::string error;
  for (int round = 0; round < 2; ++round) {  // the second call takes the cached path
    const CameraModel* model = cache.update(info, &error);
    if (!model) {
      GNL_FUZZ_CHECK(!error.empty(), "a refusal has a reason");
      continue;
    }
    GNL_FUZZ_CHECK(model->valid() && model->calibration().validationError().empty(), "");
    const cv::Size s = model->imageSize();
    GNL_FUZZ_CHECK(s.width > 0 && s.height > 0 && s.width <= 16384 && s.height <= 16384, "");
    const std::vector<cv::Point2d> px = {{0, 0}, {s.width - 1.0, s.height - 1.0}, {s.width / 2.0, s.height / 3.0}};
    const std::vector<cv::Point2d> normalized = model->undistortToNormalized(px);
    GNL_FUZZ_CHECK(normalized.size() == px.size(), "");
    model->distortNormalized(normalized);
    model->ray(px[2]);
  }
  return 0;
}

}  // namespace gnl_fuzz

GNL_FUZZ_ENTRY(fuzzRosImage)
