#include "ros_conversions.h"

#include <sensor_msgs/image_encodings.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace ground_node_localization {

namespace enc = sensor_msgs::image_encodings;

bool isSupportedEncoding(const std::string& encoding) {
  return encoding == enc::MONO8 || encoding == enc::BGR8 || encoding == enc::RGB8 || encoding == enc::BGRA8 ||
         encoding == enc::RGBA8 || encoding == enc::MONO16;
}

namespace {

// The largest frame taken: 16384 px a side, 64 Mpx (CameraCalibration::validationError's limit).
// A bigger header is a corrupt message; checking it first keeps every size computation small.
constexpr std::uint32_t kMaxImageSidePx = 16384;
constexpr std::uint64_t kMaxImagePixels = 64000000;

// The checks of toMono8 that need no OpenCV call; empty when the layout is consistent.
std::string imageLayoutError(const sensor_msgs::Image& image) {
  if (image.width == 0 || image.height == 0)
    return "empty image (" + std::to_string(image.width) + " x " + std::to_string(image.height) +
           "): the driver's message is malformed";
  if (image.width > kMaxImageSidePx || image.height > kMaxImageSidePx ||
      static_cast<std::uint64_t>(image.width) * image.height > kMaxImagePixels)
    return "image size " + std::to_string(image.width) + " x " + std::to_string(image.height) +
           " exceeds the limit of " + std::to_string(kMaxImageSidePx) +
           " px a side and 64 Mpx: the driver's message is malformed";
  const std::uint64_t channel_bytes = static_cast<std::uint64_t>(enc::bitDepth(image.encoding) / 8);
  const std::uint64_t min_step =
      image.width * static_cast<std::uint64_t>(enc::numChannels(image.encoding)) * channel_bytes;
  if (image.step < min_step)
    return "image step " + std::to_string(image.step) + " is smaller than width x bytes per pixel (" +
           std::to_string(min_step) + "): the driver's message is malformed";
  // Rows may be padded (e.g. to 4 bytes for bgr8), but every row must start on a whole channel:
  // OpenCV cannot address a mono16 row at an odd byte (cv_bridge throws "Step must be a multiple
  // of esz1"), so the step must be a multiple of the bytes per channel.
  if (image.step % channel_bytes != 0)
    return "image step " + std::to_string(image.step) + " is not a multiple of the " + std::to_string(channel_bytes) +
           " bytes per channel of " + image.encoding + ": the driver's message is malformed";
  const std::uint64_t expected = static_cast<std::uint64_t>(image.step) * image.height;
  if (image.data.size() < expected)
    return "image buffer smaller than step x height (" + std::to_string(image.data.size()) + " < " +
           std::to_string(expected) + " bytes): the driver's message is malformed";
  if (image.data.size() != expected)
    return "image buffer of " + std::to_string(image.data.size()) + " bytes is not step x height (" +
           std::to_string(expected) + "): the driver's message is malformed";
  return "";
}

// 10- and 12-bit sensors publish mono16 with the high bits empty: scaled by the bit depth the stream
// uses (the largest value seen so far, rounded up to whole bits; it only grows, so the brightness does
// not jump between frames). mono16_bits null: 16 bits.
void scaleMono16(const cv::Mat& mono16, cv::Mat* mono8, int* mono16_bits) {
  double max_value = 0.0;
  cv::minMaxLoc(mono16, nullptr, &max_value);
  int bits = mono16_bits ? std::max(8, std::min(16, *mono16_bits)) : 16;
  while (bits < 16 && max_value >= static_cast<double>(1 << bits)) ++bits;
  if (mono16_bits) *mono16_bits = bits;
  mono16.convertTo(*mono8, CV_8U, 255.0 / ((1 << bits) - 1));
}

}  // namespace

std::string toMono8(const sensor_msgs::ImageConstPtr& image, cv_bridge::CvImageConstPtr* holder, cv::Mat* mono8,
                    int* mono16_bits) {
  if (!image) return "no image";
  if (!isSupportedEncoding(image->encoding))
    return "unsupported image encoding '" + image->encoding +
           "': publish mono8 (preferred), bgr8, rgb8, bgra8, rgba8 or mono16";
  const std::string layout_error = imageLayoutError(*image);
  if (!layout_error.empty()) return layout_error;
  // Never throws: an exception here would unwind through the nodelet's callback and take the
  // whole nodelet manager down. Whatever cv_bridge or OpenCV still refuse becomes the reason.
  try {
    cv::Mat view;
    const bool host_big_endian = [] {
      const std::uint16_t one = 1;
      return *reinterpret_cast<const std::uint8_t*>(&one) == 0;
    }();
    if (image->encoding == enc::MONO16 && (image->is_bigendian != 0) != host_big_endian) {
      // cv_bridge (1.16) returns a mono16 image of the other byte order as two 8-bit channels
      // (matFromImage swaps the bytes but drops its reshape), which would pass on as a 2-channel
      // "mono8" frame: read the values here instead. The layout was checked above.
      holder->reset();
      view.create(static_cast<int>(image->height), static_cast<int>(image->width), CV_16UC1);
      const bool big = image->is_bigendian != 0;
      for (int r = 0; r < view.rows; ++r) {
        const std::uint8_t* src = &image->data[static_cast<std::size_t>(r) * image->step];
        std::uint16_t* dst = view.ptr<std::uint16_t>(r);
        for (int c = 0; c < view.cols; ++c, src += 2)
          dst[c] = static_cast<std::uint16_t>(big ? (src[0] << 8 | src[1]) : (src[0] | src[1] << 8));
      }
    } else {
      *holder = cv_bridge::toCvShare(image);  // wraps the message's buffer, no copy
      view = (*holder)->image;
    }
    if (image->encoding == enc::MONO8) {
      *mono8 = view;
    } else if (image->encoding == enc::MONO16) {
      scaleMono16(view, mono8, mono16_bits);
    } else if (image->encoding == enc::BGR8) {
      cv::cvtColor(view, *mono8, cv::COLOR_BGR2GRAY);
    } else if (image->encoding == enc::RGB8) {
      cv::cvtColor(view, *mono8, cv::COLOR_RGB2GRAY);
    } else if (image->encoding == enc::BGRA8) {
      cv::cvtColor(view, *mono8, cv::COLOR_BGRA2GRAY);
    } else {
      cv::cvtColor(view, *mono8, cv::COLOR_RGBA2GRAY);
    }
    // Whatever cv_bridge hands back, only a mono8 frame of the header's size goes on.
    if (mono8->type() != CV_8UC1 || mono8->cols != static_cast<int>(image->width) ||
        mono8->rows != static_cast<int>(image->height)) {
      holder->reset();
      *mono8 = cv::Mat();
      return "the " + image->encoding + " image did not convert to a " + std::to_string(image->width) + " x " +
             std::to_string(image->height) + " mono8 frame: publish mono8";
    }
  } catch (const cv_bridge::Exception& e) {
    holder->reset();
    return std::string("cv_bridge refused the image: ") + e.what();
  } catch (const cv::Exception& e) {
    holder->reset();
    return std::string("OpenCV refused the image: ") + e.what();
  } catch (const std::exception& e) {
    holder->reset();
    return std::string("the image could not be converted: ") + e.what();
  }
  return "";
}

// ---- compressed images ---------------------------------------------------------------------------

namespace {

enum class Codec { kJpeg, kPng };

struct CompressedHeader {
  Codec codec = Codec::kJpeg;
  std::uint32_t width = 0, height = 0;
};

std::uint32_t bigEndian16(const std::uint8_t* p) { return static_cast<std::uint32_t>(p[0]) << 8 | p[1]; }
std::uint32_t bigEndian32(const std::uint8_t* p) { return bigEndian16(p) << 16 | bigEndian16(p + 2); }

// The codec by its signature and the frame size from its header (PNG's IHDR, JPEG's SOF segment), without
// decoding anything. Empty string when both were found.
std::string readCompressedHeader(const std::vector<std::uint8_t>& data, CompressedHeader* header) {
  static const std::uint8_t kPngSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  if (data.size() >= 8 && std::equal(kPngSignature, kPngSignature + 8, data.begin())) {
    header->codec = Codec::kPng;
    // signature, IHDR length (4), "IHDR", width (4), height (4), bit depth, colour type
    if (data.size() < 26 || std::string(data.begin() + 12, data.begin() + 16) != "IHDR")
      return "PNG data of " + std::to_string(data.size()) + " bytes has no IHDR header: truncated or corrupt";
    header->width = bigEndian32(&data[16]);
    header->height = bigEndian32(&data[20]);
    return "";
  }
  if (data.size() >= 3 && data[0] == 0xff && data[1] == 0xd8 && data[2] == 0xff) {
    header->codec = Codec::kJpeg;
    std::size_t i = 2;
    while (i + 4 <= data.size()) {
      if (data[i] != 0xff) return "JPEG data is corrupt (no marker at byte " + std::to_string(i) + ")";
      const std::uint8_t marker = data[i + 1];
      if (marker == 0xff) {  // fill byte
        ++i;
        continue;
      }
      if (marker == 0x01 || (marker >= 0xd0 && marker <= 0xd7)) {  // no length
        i += 2;
        continue;
      }
      const std::size_t length = bigEndian16(&data[i + 2]);
      if (length < 2) return "JPEG data is corrupt (segment of length " + std::to_string(length) + ")";
      const bool start_of_frame = marker >= 0xc0 && marker <= 0xcf && marker != 0xc4 && marker != 0xc8 && marker != 0xcc;
      if (start_of_frame) {
        if (i + 9 > data.size() || length < 8) break;
        header->height = bigEndian16(&data[i + 5]);
        header->width = bigEndian16(&data[i + 7]);
        return "";
      }
      if (marker == 0xda || marker == 0xd9) return "JPEG data has no frame header (SOF) before its scan: corrupt";
      i += 2 + length;
    }
    return "JPEG data of " + std::to_string(data.size()) + " bytes ends before its frame header: truncated";
  }
  if (data.empty()) return "empty compressed image: the driver's message is malformed";
  return "compressed data is neither JPEG nor PNG (first bytes do not match either signature)";
}

}  // namespace

std::string decodeCompressedToMono8(const sensor_msgs::CompressedImage& compressed, cv::Mat* mono8, int* mono16_bits) {
  *mono8 = cv::Mat();
  // compressed_image_transport writes "jpeg", "png" or "<encoding>; jpeg compressed <encoding>";
  // compressedDepth ("16UC1; compressedDepth png") prefixes the PNG with a depth header: not an image.
  const std::string& format = compressed.format;
  if (format.find("compressedDepth") != std::string::npos)
    return "compressed format '" + format + "' is a depth image (compressedDepth): publish the camera's images";
  CompressedHeader header;
  const std::string header_error = readCompressedHeader(compressed.data, &header);
  if (!header_error.empty()) return header_error + " (format '" + format + "'): publish JPEG or PNG images";
  const char* codec = header.codec == Codec::kPng ? "PNG" : "JPEG";
  if (header.width == 0 || header.height == 0 || header.width > kMaxImageSidePx || header.height > kMaxImageSidePx ||
      static_cast<std::uint64_t>(header.width) * header.height > kMaxImagePixels)
    return std::string(codec) + " header says " + std::to_string(header.width) + " x " + std::to_string(header.height) +
           " px: empty or over the limit of " + std::to_string(kMaxImageSidePx) +
           " px a side and 64 Mpx; the data is corrupt";
  if (header.codec == Codec::kJpeg) {
    // libjpeg decodes a truncated file into a frame with a grey bottom, and only warns: the end marker
    // (FF D9, maybe followed by a few padding bytes) says that the data is whole.
    const auto& d = compressed.data;
    bool whole = false;
    for (std::size_t i = d.size() >= 10 ? d.size() - 10 : 0; i + 1 < d.size() && !whole; ++i)
      whole = d[i] == 0xff && d[i + 1] == 0xd9;
    if (!whole)
      return "JPEG data of " + std::to_string(d.size()) + " bytes ends without its end marker: truncated";
  }
  // Never throws (see toMono8): whatever OpenCV refuses becomes the reason.
  try {
    const cv::Mat encoded(1, static_cast<int>(compressed.data.size()), CV_8UC1,
                          const_cast<std::uint8_t*>(compressed.data.data()));
    const cv::Mat decoded = cv::imdecode(encoded, cv::IMREAD_UNCHANGED);
    if (decoded.empty())
      return std::string(codec) + " data of " + std::to_string(compressed.data.size()) +
             " bytes does not decode: truncated or corrupt";
    if (decoded.cols != static_cast<int>(header.width) || decoded.rows != static_cast<int>(header.height))
      return std::string(codec) + " decoded to " + std::to_string(decoded.cols) + " x " + std::to_string(decoded.rows) +
             " px, its header says " + std::to_string(header.width) + " x " + std::to_string(header.height) +
             ": corrupt data";
    cv::Mat depth8;
    if (decoded.depth() == CV_8U) {
      depth8 = decoded;
    } else if (decoded.depth() == CV_16U && decoded.channels() == 1) {
      scaleMono16(decoded, &depth8, mono16_bits);
    } else if (decoded.depth() == CV_16U) {
      decoded.convertTo(depth8, CV_8U, 1.0 / 256.0);
    } else {
      return std::string(codec) + " of pixel depth " + std::to_string(decoded.elemSize1() * 8) +
             " bits is not an 8- or 16-bit camera image";
    }
    if (depth8.channels() == 1) *mono8 = depth8;
    else if (depth8.channels() == 3) cv::cvtColor(depth8, *mono8, cv::COLOR_BGR2GRAY);  // imdecode gives BGR
    else if (depth8.channels() == 4) cv::cvtColor(depth8, *mono8, cv::COLOR_BGRA2GRAY);
    else if (depth8.channels() == 2) cv::extractChannel(depth8, *mono8, 0);  // grey + alpha
    else return std::string(codec) + " with " + std::to_string(depth8.channels()) + " channels is not a camera image";
  } catch (const cv::Exception& e) {
    *mono8 = cv::Mat();
    return std::string("OpenCV refused the ") + codec + " data: " + e.what();
  } catch (const std::exception& e) {
    *mono8 = cv::Mat();
    return std::string("the ") + codec + " data could not be decoded: " + e.what();
  }
  if (mono8->type() != CV_8UC1) {
    *mono8 = cv::Mat();
    return std::string("the ") + codec + " image did not convert to a mono8 frame";
  }
  return "";
}

sensor_msgs::ImagePtr compressedToMono8Image(const sensor_msgs::CompressedImage& compressed, std::string* error,
                                             int* mono16_bits) {
  cv::Mat mono8;
  std::string why = decodeCompressedToMono8(compressed, &mono8, mono16_bits);
  sensor_msgs::ImagePtr image;
  if (why.empty()) {
    try {
      image.reset(new sensor_msgs::Image);
      image->header = compressed.header;
      image->encoding = enc::MONO8;
      image->is_bigendian = 0;
      image->width = static_cast<std::uint32_t>(mono8.cols);
      image->height = static_cast<std::uint32_t>(mono8.rows);
      image->step = image->width;
      image->data.resize(static_cast<std::size_t>(image->step) * image->height);
      cv::Mat view(mono8.rows, mono8.cols, CV_8UC1, image->data.data(), image->step);
      mono8.copyTo(view);  // the one copy: imdecode cannot write into the message's buffer
    } catch (const std::exception& e) {
      image.reset();
      why = std::string("the decoded image could not be copied: ") + e.what();
    }
  }
  if (error) *error = why;
  return image;
}

std::string baseImageTopic(const std::string& topic) {
  const std::string suffix = "/compressed";
  if (topic.size() > suffix.size() && topic.compare(topic.size() - suffix.size(), suffix.size(), suffix) == 0)
    return topic.substr(0, topic.size() - suffix.size());
  return topic;
}

CameraCalibration calibrationFromCameraInfo(const sensor_msgs::CameraInfo& info) {
  CameraCalibration c;
  // Saturated, not wrapped: a uint32 over INT_MAX would turn negative or small; saturated, the
  // validation refuses it by its size.
  const auto toInt = [](std::uint32_t v) {
    return static_cast<int>(std::min<std::uint32_t>(v, static_cast<std::uint32_t>(std::numeric_limits<int>::max())));
  };
  c.width = toInt(info.width);
  c.height = toInt(info.height);
  c.distortion_model = info.distortion_model;
  c.D.assign(info.D.begin(), info.D.end());
  for (int i = 0; i < 9; ++i) c.K[i] = info.K[i], c.R[i] = info.R[i];
  for (int i = 0; i < 12; ++i) c.P[i] = info.P[i];
  // A driver that leaves R all zero means "no rectification" (monocular): identity.
  bool r_zero = true;
  for (double v : c.R) r_zero = r_zero && v == 0.0;
  if (r_zero) c.R = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  return c;
}

const CameraModel* CameraModelCache::update(const sensor_msgs::CameraInfo& info, std::string* error) {
  const bool same = have_last_ && info.width == last_.width && info.height == last_.height &&
                    info.distortion_model == last_.distortion_model && info.D == last_.D && info.K == last_.K &&
                    info.R == last_.R && info.P == last_.P;
  if (!same) {
    last_ = info;
    have_last_ = true;
    last_error_.clear();
    last_valid_ = CameraModel::create(calibrationFromCameraInfo(info), &model_, &last_error_);
  }
  if (!last_valid_) {
    if (error)
      *error = "camera_info is not a usable calibration (" + last_error_ +
               "): calibrate the camera and publish its camera_info (plumb_bob or rational_polynomial)";
    return nullptr;
  }
  return &model_;
}

bool TimeJumpDetector::jumpedBack(double stamp_sec, double tolerance_sec) {
  const bool jumped = have_last_ && stamp_sec < last_ - tolerance_sec;
  last_ = stamp_sec;
  have_last_ = true;
  return jumped;
}

void appendTimes(const StageTimes& times, std::vector<std::string>* names, std::vector<float>* ms) {
  for (const StageTime& t : times) {
    names->push_back(t.name);
    ms->push_back(static_cast<float>(t.ms));
  }
}

void fillRegionMsg(const NodeDetectorResult& result, NodeRegion* msg) {
  msg->found = result.found;
  msg->reason = reasonName(result.reason);
  msg->detail = result.detail;
  const NodeRoi& roi = result.roi;
  msg->roi.x_offset = static_cast<uint32_t>(std::max(0, roi.rect.x));
  msg->roi.y_offset = static_cast<uint32_t>(std::max(0, roi.rect.y));
  msg->roi.width = static_cast<uint32_t>(std::max(0, roi.rect.width));
  msg->roi.height = static_cast<uint32_t>(std::max(0, roi.rect.height));
  msg->centre_x = roi.centre.x;
  msg->centre_y = roi.centre.y;
  for (const FeatureCluster& c : roi.clusters) {
    msg->cluster_x.push_back(c.centre.x);
    msg->cluster_y.push_back(c.centre.y);
    msg->cluster_rms_px.push_back(c.rms_radius_px);
    msg->cluster_features.push_back(c.feature_count);
  }
  msg->feature_count = roi.feature_count;
  msg->frame_keypoints = result.frame_keypoints;
  msg->matched_keypoints = result.matched_keypoints;
  msg->sticker_px = roi.sticker_px;
  msg->min_code_px = roi.min_code_px;
  msg->max_code_px = roi.max_code_px;
  msg->focus_measure = roi.focus_measure;
  msg->mean_intensity = roi.mean_intensity;
  msg->sharp = roi.sharp;
  msg->at_border = roi.at_border;
  appendTimes(result.times, &msg->stage_names, &msg->stage_ms);
}

NodeRoi roiFromMsg(const NodeRegion& msg) {
  NodeRoi roi;
  roi.rect = cv::Rect(static_cast<int>(msg.roi.x_offset), static_cast<int>(msg.roi.y_offset),
                      static_cast<int>(msg.roi.width), static_cast<int>(msg.roi.height));
  roi.centre = {msg.centre_x, msg.centre_y};
  const std::size_t n = std::min({msg.cluster_x.size(), msg.cluster_y.size(), msg.cluster_rms_px.size(),
                                  msg.cluster_features.size()});
  for (std::size_t i = 0; i < n; ++i) {
    FeatureCluster c;
    c.centre = {msg.cluster_x[i], msg.cluster_y[i]};
    c.rms_radius_px = msg.cluster_rms_px[i];
    c.feature_count = msg.cluster_features[i];
    roi.clusters.push_back(c);
  }
  roi.feature_count = msg.feature_count;
  roi.sticker_px = msg.sticker_px;
  roi.min_code_px = msg.min_code_px;
  roi.max_code_px = msg.max_code_px;
  roi.focus_measure = msg.focus_measure;
  roi.mean_intensity = msg.mean_intensity;
  roi.sharp = msg.sharp;
  roi.at_border = msg.at_border;
  return roi;
}

void fillPredictionMsg(const PredictedNode& node, const TrackerParams& params, NodeRegion* msg) {
  const GridPrediction grid = gridPredictionOf(node, params);
  msg->found_by = NodeRegion::FOUND_BY_TRACKING;
  msg->tracking_reason.clear();
  msg->predicted_node_id = node.node_id;
  for (int k = 0; k < 9; ++k) {
    msg->predicted_cells_px[2 * k] = node.cells_px[k].x;
    msg->predicted_cells_px[2 * k + 1] = node.cells_px[k].y;
  }
  msg->predicted_code_px = static_cast<float>(node.code_px);
  for (int i = 0; i < 4; ++i) msg->predicted_centre_covariance[i] = static_cast<float>(node.centre_covariance(i / 2, i % 2));
  msg->search_radius_px = static_cast<float>(grid.search_radius_px);
  msg->blur_px[0] = static_cast<float>(node.blur_px[0]);
  msg->blur_px[1] = static_cast<float>(node.blur_px[1]);
  msg->gate_sigmas = static_cast<float>(params.window_sigmas);
  msg->gate_floor_px = static_cast<float>(params.window_margin_px);
  msg->min_cells = params.min_cells;
  for (int i = 0; i < 4; ++i) {
    msg->predicted_corners_px[2 * i] = node.corners_px[i].x;
    msg->predicted_corners_px[2 * i + 1] = node.corners_px[i].y;
  }
  msg->predicted_node_in_camera = toPoseMsg(node.node_in_camera);
  msg->predicted_tilt_sigma_rad = static_cast<float>(node.tilt_sigma_rad);
}

bool predictionFromMsg(const NodeRegion& msg, GridPrediction* prediction, PredictedNode* gate, TrackerParams* params) {
  if (msg.found_by != NodeRegion::FOUND_BY_TRACKING) return false;
  auto finite = [](float v) { return std::isfinite(v); };
  for (float v : msg.predicted_cells_px)
    if (!finite(v)) return false;
  for (float v : msg.predicted_centre_covariance)
    if (!finite(v)) return false;
  if (!finite(msg.predicted_code_px) || !finite(msg.search_radius_px) || !finite(msg.blur_px[0]) ||
      !finite(msg.blur_px[1]) || !(msg.gate_sigmas > 0) || !finite(msg.gate_sigmas) || !finite(msg.gate_floor_px))
    return false;
  for (int k = 0; k < 9; ++k) prediction->cells_px[k] = {msg.predicted_cells_px[2 * k], msg.predicted_cells_px[2 * k + 1]};
  prediction->window = roiFromMsg(msg).rect;
  prediction->code_px = msg.predicted_code_px;
  prediction->search_radius_px = msg.search_radius_px;
  prediction->blur_px = {msg.blur_px[0], msg.blur_px[1]};
  prediction->min_cells = msg.min_cells;
  for (float v : msg.predicted_corners_px)
    if (!finite(v)) return false;
  for (int i = 0; i < 4; ++i) prediction->corners_px[i] = {msg.predicted_corners_px[2 * i], msg.predicted_corners_px[2 * i + 1]};
  // The predicted pose is optional (a smeared fit's tilt): one that is not finite or not a unit
  // quaternion leaves none (tilt sigma 0), so that the fit cannot hold a broken tilt.
  prediction->tilt_sigma_rad = 0.0;
  const geometry_msgs::Pose& pose = msg.predicted_node_in_camera;
  const double q_norm = std::sqrt(pose.orientation.x * pose.orientation.x + pose.orientation.y * pose.orientation.y +
                                  pose.orientation.z * pose.orientation.z + pose.orientation.w * pose.orientation.w);
  if (std::isfinite(pose.position.x + pose.position.y + pose.position.z) && std::fabs(q_norm - 1.0) < 1e-3 &&
      finite(msg.predicted_tilt_sigma_rad) && msg.predicted_tilt_sigma_rad > 0) {
    prediction->node_in_camera = fromPoseMsg(pose);
    prediction->tilt_sigma_rad = msg.predicted_tilt_sigma_rad;
  }
  prediction->centre_sigma_px = largestPositionSigma(
      msg.predicted_centre_covariance[0], msg.predicted_centre_covariance[1], msg.predicted_centre_covariance[3]);
  gate->node_id = msg.predicted_node_id;
  gate->centre_px = prediction->cells_px[4];
  gate->centre_covariance = cv::Matx22d(msg.predicted_centre_covariance[0], msg.predicted_centre_covariance[1],
                                        msg.predicted_centre_covariance[2], msg.predicted_centre_covariance[3]);
  params->window_sigmas = msg.gate_sigmas;
  params->window_margin_px = msg.gate_floor_px;
  return true;
}

void fillJointPredictionsMsg(const TrackPrediction& prediction, const std::vector<int>& indices,
                             const TrackerParams& params, NodeRegion* msg) {
  for (int index : indices) {
    const PredictedNode& node = prediction.nodes[static_cast<std::size_t>(index)];
    const GridPrediction grid = gridPredictionOf(node, params);
    msg->joint_node_ids.push_back(node.node_id);
    for (int k = 0; k < 9; ++k) {
      msg->joint_cells_px.push_back(node.cells_px[k].x);
      msg->joint_cells_px.push_back(node.cells_px[k].y);
    }
    msg->joint_code_px.push_back(static_cast<float>(node.code_px));
    for (int i = 0; i < 4; ++i) msg->joint_centre_covariance.push_back(static_cast<float>(node.centre_covariance(i / 2, i % 2)));
    for (int v : {node.window.x, node.window.y, node.window.width, node.window.height}) msg->joint_window.push_back(v);
    msg->joint_search_radius_px.push_back(static_cast<float>(grid.search_radius_px));
    msg->joint_blur_px.push_back(static_cast<float>(node.blur_px[0]));
    msg->joint_blur_px.push_back(static_cast<float>(node.blur_px[1]));
  }
}

bool jointPredictionsFromMsg(const NodeRegion& msg, std::vector<JointPrediction>* out, std::string* error) {
  out->clear();
  const std::size_t n = msg.joint_node_ids.size();
  if (msg.joint_cells_px.size() != 18 * n || msg.joint_code_px.size() != n || msg.joint_centre_covariance.size() != 4 * n ||
      msg.joint_window.size() != 4 * n || msg.joint_search_radius_px.size() != n || msg.joint_blur_px.size() != 2 * n) {
    *error = "the joint_* arrays of the region disagree in length with joint_node_ids (" + std::to_string(n) + " nodes)";
    return false;
  }
  auto finite = [](const std::vector<float>& values) {
    return std::all_of(values.begin(), values.end(), [](float v) { return std::isfinite(v); });
  };
  if (!finite(msg.joint_cells_px) || !finite(msg.joint_code_px) || !finite(msg.joint_centre_covariance) ||
      !finite(msg.joint_search_radius_px) || !finite(msg.joint_blur_px)) {
    *error = "a joint_* value of the region is not finite";
    return false;
  }
  for (std::size_t i = 0; i < n; ++i) {
    JointPrediction p;
    for (int k = 0; k < 9; ++k) p.grid.cells_px[k] = {msg.joint_cells_px[18 * i + 2 * k], msg.joint_cells_px[18 * i + 2 * k + 1]};
    p.grid.window = cv::Rect(msg.joint_window[4 * i], msg.joint_window[4 * i + 1], std::max(0, msg.joint_window[4 * i + 2]),
                             std::max(0, msg.joint_window[4 * i + 3]));
    p.grid.code_px = msg.joint_code_px[i];
    p.grid.search_radius_px = msg.joint_search_radius_px[i];
    p.grid.blur_px = {msg.joint_blur_px[2 * i], msg.joint_blur_px[2 * i + 1]};
    p.grid.min_cells = msg.min_cells;
    const float* c = &msg.joint_centre_covariance[4 * i];
    p.grid.centre_sigma_px = largestPositionSigma(c[0], c[1], c[3]);
    p.gate.node_id = msg.joint_node_ids[i];
    p.gate.centre_px = p.grid.cells_px[4];
    p.gate.centre_covariance = cv::Matx22d(c[0], c[1], c[2], c[3]);
    out->push_back(p);
  }
  return true;
}

void fillJointGridsMsg(const std::vector<OtherNodeGrid>& grids, CodeReading* msg) {
  for (const OtherNodeGrid& other : grids) {
    msg->joint_node_ids.push_back(other.node_id);
    for (int k = 0; k < 9; ++k) {
      msg->joint_lattice_px.push_back(other.grid.lattice_px[k].x);
      msg->joint_lattice_px.push_back(other.grid.lattice_px[k].y);
      msg->joint_cell_found.push_back(other.grid.cell_found[k]);
    }
  }
}

bool jointGridsFromMsg(const CodeReading& msg, std::vector<OtherNodeGrid>* out, std::string* error) {
  out->clear();
  const std::size_t n = msg.joint_node_ids.size();
  if (msg.joint_lattice_px.size() != 18 * n || msg.joint_cell_found.size() != 9 * n) {
    *error = "the joint_* arrays of the code reading disagree in length with joint_node_ids (" + std::to_string(n) +
             " nodes)";
    return false;
  }
  if (!std::all_of(msg.joint_lattice_px.begin(), msg.joint_lattice_px.end(), [](float v) { return std::isfinite(v); })) {
    *error = "a joint_lattice_px value of the code reading is not finite";
    return false;
  }
  for (std::size_t i = 0; i < n; ++i) {
    OtherNodeGrid other;
    other.node_id = msg.joint_node_ids[i];
    other.grid.found = other.grid.labelled = true;
    other.grid.min_cells = std::max(4, std::min(9, static_cast<int>(msg.region.min_cells)));
    for (int k = 0; k < 9; ++k) {
      other.grid.lattice_px[k] = {msg.joint_lattice_px[18 * i + 2 * k], msg.joint_lattice_px[18 * i + 2 * k + 1]};
      other.grid.cell_found[k] = msg.joint_cell_found[9 * i + k];
    }
    out->push_back(other);
  }
  return true;
}

void fillTrackingStateMsg(const TrackState& state, TrackingState* msg) {
  msg->trusted = state.trusted;
  msg->reason = state.reason;
  msg->anchor_stamp = state.anchor_stamp_s;
  msg->anchor_base_in_map = {state.anchor_base_in_map.x, state.anchor_base_in_map.y, state.anchor_base_in_map.yaw};
  for (int i = 0; i < 9; ++i) msg->anchor_covariance[i] = state.anchor_covariance(i / 3, i % 3);
  msg->anchor_base_in_odom = {state.anchor_base_in_odom.x, state.anchor_base_in_odom.y, state.anchor_base_in_odom.yaw};
  msg->odom_origin_z = state.odom_origin_z_m;
  msg->anchor_odom_z = state.anchor_odom_z_m;
  msg->vo_scale_error = state.fusion.vo_scale_error;
  msg->vo_heading_rw_deg_per_sqrt_s = state.fusion.vo_heading_rw_deg_per_sqrt_s;
  msg->max_fix_age = state.fusion.max_fix_age_s;
  msg->measured_exposure_s = state.measured_exposure_s;
  msg->start_unconfirmed = state.start_unconfirmed;
  msg->projection_max_distance = state.fusion.projection_max_distance_m;
  msg->camera_anchor = state.camera_anchor;
  msg->camera_anchor_node_id = state.camera_anchor_node_id;
  msg->camera_anchor_stamp = state.camera_anchor_stamp_s;
  msg->camera_anchor_in_map = toPoseMsg(state.camera_anchor_in_map);
  for (int i = 0; i < 36; ++i) msg->camera_anchor_covariance[i] = state.camera_anchor_covariance(i / 6, i % 6);
  msg->camera_anchor_base_in_odom = toPoseMsg(state.camera_anchor_base_in_odom);
  msg->mount_position_sigma = state.mount_position_sigma_m;
  msg->mount_rotation_sigma = state.mount_rotation_sigma_rad;
}

bool trackStateFromMsg(const TrackingState& msg, TrackState* state, std::string* error) {
  std::vector<double> values = {msg.anchor_stamp, msg.odom_origin_z, msg.anchor_odom_z, msg.vo_scale_error,
                                msg.vo_heading_rw_deg_per_sqrt_s, msg.max_fix_age, msg.projection_max_distance,
                                msg.measured_exposure_s};
  values.insert(values.end(), msg.anchor_base_in_map.begin(), msg.anchor_base_in_map.end());
  values.insert(values.end(), msg.anchor_covariance.begin(), msg.anchor_covariance.end());
  values.insert(values.end(), msg.anchor_base_in_odom.begin(), msg.anchor_base_in_odom.end());
  for (double v : values)
    if (!std::isfinite(v)) {
      *error = "a tracking state field is not finite";
      return false;
    }
  state->stamp_s = msg.header.stamp.toSec();
  state->trusted = msg.trusted;
  state->reason = msg.reason;
  state->anchor_stamp_s = msg.anchor_stamp;
  state->anchor_base_in_map = {msg.anchor_base_in_map[0], msg.anchor_base_in_map[1], msg.anchor_base_in_map[2]};
  for (int i = 0; i < 9; ++i) state->anchor_covariance(i / 3, i % 3) = msg.anchor_covariance[i];
  state->anchor_base_in_odom = {msg.anchor_base_in_odom[0], msg.anchor_base_in_odom[1], msg.anchor_base_in_odom[2]};
  state->odom_origin_z_m = msg.odom_origin_z;
  state->anchor_odom_z_m = msg.anchor_odom_z;
  state->fusion.vo_scale_error = msg.vo_scale_error;
  state->fusion.vo_heading_rw_deg_per_sqrt_s = msg.vo_heading_rw_deg_per_sqrt_s;
  state->fusion.max_fix_age_s = msg.max_fix_age;
  state->measured_exposure_s = std::max(0.0, msg.measured_exposure_s);  // negative: none
  state->start_unconfirmed = msg.start_unconfirmed;
  state->fusion.projection_max_distance_m = msg.projection_max_distance;
  state->mount_position_sigma_m = msg.mount_position_sigma;
  state->mount_rotation_sigma_rad = msg.mount_rotation_sigma;
  state->camera_anchor = false;
  if (msg.camera_anchor) {
    // A broken anchor is refused with the rest: the planar anchor alone would hide the fault.
    std::vector<double> anchor = {msg.camera_anchor_stamp};
    anchor.insert(anchor.end(), msg.camera_anchor_covariance.begin(), msg.camera_anchor_covariance.end());
    for (const geometry_msgs::Pose* p : {&msg.camera_anchor_in_map, &msg.camera_anchor_base_in_odom})
      anchor.insert(anchor.end(), {p->position.x, p->position.y, p->position.z, p->orientation.x, p->orientation.y,
                                   p->orientation.z, p->orientation.w});
    for (double v : anchor)
      if (!std::isfinite(v)) {
        *error = "the tracking state's camera anchor is not finite";
        return false;
      }
    for (const geometry_msgs::Pose* p : {&msg.camera_anchor_in_map, &msg.camera_anchor_base_in_odom}) {
      const double n = std::sqrt(p->orientation.x * p->orientation.x + p->orientation.y * p->orientation.y +
                                 p->orientation.z * p->orientation.z + p->orientation.w * p->orientation.w);
      if (std::fabs(n - 1.0) > 1e-3) {
        *error = "the tracking state's camera anchor has a quaternion that is not unit";
        return false;
      }
    }
    for (int i = 0; i < 6; ++i)
      if (msg.camera_anchor_covariance[7 * i] < 0.0) {
        *error = "the tracking state's camera anchor covariance has a negative variance";
        return false;
      }
    state->camera_anchor = true;
    state->camera_anchor_node_id = msg.camera_anchor_node_id;
    state->camera_anchor_stamp_s = msg.camera_anchor_stamp;
    state->camera_anchor_in_map = fromPoseMsg(msg.camera_anchor_in_map);
    for (int i = 0; i < 36; ++i) state->camera_anchor_covariance(i / 6, i % 6) = msg.camera_anchor_covariance[i];
    state->camera_anchor_base_in_odom = fromPoseMsg(msg.camera_anchor_base_in_odom);
  }
  if (!std::isfinite(msg.mount_position_sigma) || !std::isfinite(msg.mount_rotation_sigma) ||
      msg.mount_position_sigma < 0 || msg.mount_rotation_sigma < 0) {
    *error = "the tracking state's mount uncertainty is not a finite, non-negative number";
    return false;
  }
  return true;
}

void fillCodeReadingMsg(const CodeReadResult& result, CodeReading* msg) {
  msg->attempted = result.attempted;
  msg->skipped_because = result.skipped_because;
  msg->timed_out = result.timed_out;
  msg->node_id = result.node_id;
  msg->match_detail = result.match.attempted ? result.match.detail : std::string();
  for (const DecodedCode& code : result.codes) {
    Code c;
    c.payload = code.payload;
    c.accepted = code.accepted;
    c.refusal = code.refusal;
    c.node_id = code.node_id;
    c.cell = code.cell;
    c.matched = code.matched;
    for (int k = 0; k < 4; ++k) {
      c.corners[2 * k] = code.corners[k].x;
      c.corners[2 * k + 1] = code.corners[k].y;
    }
    msg->codes.push_back(c);
  }
  appendTimes(result.times, &msg->stage_names, &msg->stage_ms);
}

void fillGridMsg(const NodeGrid& grid, CodeReading* msg) {
  msg->grid_found = grid.found;
  msg->grid_reason = reasonName(grid.reason);
  msg->grid_detail = grid.detail;
  for (int k = 0; k < 9; ++k) {
    msg->grid_lattice_px[2 * k] = grid.lattice_px[k].x;
    msg->grid_lattice_px[2 * k + 1] = grid.lattice_px[k].y;
  }
  msg->grid_code_px = static_cast<float>(grid.code_px);
  msg->grid_by_find_circles_grid = grid.by_find_circles_grid;
  msg->grid_labelled = grid.labelled;
  for (int k = 0; k < 9; ++k) msg->grid_cell_found[k] = grid.cell_found[k];
  msg->grid_min_cells = static_cast<uint8_t>(std::max(0, std::min(9, grid.min_cells)));
  for (const cv::Point2f& p : grid.peaks_px) {
    msg->grid_peaks_px.push_back(p.x);
    msg->grid_peaks_px.push_back(p.y);
  }
  msg->grid_by_blur_model = grid.by_blur_model;
  msg->grid_pixel_sigma_px = static_cast<float>(grid.pixel_sigma_px);
  msg->grid_smear_factor = static_cast<float>(grid.smear_factor);
  msg->grid_prior_node_in_camera = toPoseMsg(grid.prior_node_in_camera);
  msg->grid_prior_tilt_sigma_rad = static_cast<float>(grid.prior_tilt_sigma_rad);
  appendTimes(grid.times, &msg->stage_names, &msg->stage_ms);
}

NodeGrid gridFromMsg(const CodeReading& msg) {
  NodeGrid grid;
  grid.found = msg.grid_found;
  grid.reason = msg.grid_found ? FailureReason::kNone
                               : (msg.grid_reason == "node_at_border" ? FailureReason::kNodeAtBorder
                                                                      : FailureReason::kNoGrid);
  grid.detail = msg.grid_detail;
  for (int k = 0; k < 9; ++k) grid.lattice_px[k] = {msg.grid_lattice_px[2 * k], msg.grid_lattice_px[2 * k + 1]};
  grid.code_px = msg.grid_code_px;
  grid.by_find_circles_grid = msg.grid_by_find_circles_grid;
  grid.labelled = msg.grid_labelled;
  // A searched grid is whole (a message that leaves the mask at its default says nothing else).
  for (int k = 0; k < 9; ++k) grid.cell_found[k] = !msg.grid_labelled || msg.grid_cell_found[k];
  grid.min_cells = msg.grid_labelled ? std::max(4, std::min(9, static_cast<int>(msg.grid_min_cells))) : 9;
  for (std::size_t i = 0; i + 1 < msg.grid_peaks_px.size(); i += 2)
    grid.peaks_px.emplace_back(msg.grid_peaks_px[i], msg.grid_peaks_px[i + 1]);
  grid.by_blur_model = msg.grid_labelled && msg.grid_by_blur_model;
  grid.pixel_sigma_px = std::isfinite(msg.grid_pixel_sigma_px) ? std::max(0.0f, msg.grid_pixel_sigma_px) : 0.0;
  grid.smear_factor = grid.by_blur_model && std::isfinite(msg.grid_smear_factor) ? std::max(0.0f, msg.grid_smear_factor) : 0.0;
  // A smeared grid's tilt only from a finite pose with a unit quaternion; otherwise none (a free PnP).
  const geometry_msgs::Pose& pose = msg.grid_prior_node_in_camera;
  const double q_norm = std::sqrt(pose.orientation.x * pose.orientation.x + pose.orientation.y * pose.orientation.y +
                                  pose.orientation.z * pose.orientation.z + pose.orientation.w * pose.orientation.w);
  if (grid.by_blur_model && std::isfinite(pose.position.x + pose.position.y + pose.position.z) &&
      std::fabs(q_norm - 1.0) < 1e-3 && std::isfinite(msg.grid_prior_tilt_sigma_rad) && msg.grid_prior_tilt_sigma_rad > 0) {
    grid.prior_node_in_camera = fromPoseMsg(pose);
    grid.prior_tilt_sigma_rad = msg.grid_prior_tilt_sigma_rad;
  }
  return grid;
}

CodeReadResult codesFromMsg(const CodeReading& msg) {
  CodeReadResult result;
  result.attempted = msg.attempted;
  result.skipped_because = msg.skipped_because;
  result.timed_out = msg.timed_out;
  result.node_id = msg.node_id;
  for (const Code& c : msg.codes) {
    DecodedCode code;
    code.payload = c.payload;
    code.accepted = c.accepted;
    code.refusal = c.refusal;
    code.node_id = c.node_id;
    code.cell = c.cell;
    code.matched = c.matched;
    cv::Point2f sum(0, 0);
    for (int k = 0; k < 4; ++k) {
      code.corners[k] = {c.corners[2 * k], c.corners[2 * k + 1]};
      sum += code.corners[k];
    }
    code.centre = sum * 0.25f;
    result.codes.push_back(code);
  }
  return result;
}

geometry_msgs::Pose toPoseMsg(const Pose& pose) {
  geometry_msgs::Pose msg;
  msg.position.x = pose.translation[0];
  msg.position.y = pose.translation[1];
  msg.position.z = pose.translation[2];
  const cv::Vec4d q = pose.quaternionXyzw();
  msg.orientation.x = q[0];
  msg.orientation.y = q[1];
  msg.orientation.z = q[2];
  msg.orientation.w = q[3];
  return msg;
}

namespace {
Pose fromParts(double x, double y, double z, double qx, double qy, double qz, double qw) {
  const double n = std::sqrt(qx * qx + qy * qy + qz * qz + qw * qw);
  if (n > 0) qx /= n, qy /= n, qz /= n, qw /= n;
  Pose p;
  p.translation = {x, y, z};
  p.rotation = cv::Matx33d(1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw),
                           2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw),
                           2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy));
  return p;
}
}  // namespace

Pose fromTransformMsg(const geometry_msgs::Transform& t) {
  return fromParts(t.translation.x, t.translation.y, t.translation.z, t.rotation.x, t.rotation.y, t.rotation.z,
                   t.rotation.w);
}

Pose fromPoseMsg(const geometry_msgs::Pose& p) {
  return fromParts(p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y, p.orientation.z,
                   p.orientation.w);
}

}  // namespace ground_node_localization
