#include "ros_conversions.h"

#include <sensor_msgs/image_encodings.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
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
      // 10- and 12-bit sensors publish mono16 with the high bits empty: scale by the bit depth the
      // stream uses (the largest value seen so far, rounded up to whole bits; it only grows, so the
      // brightness does not jump between frames).
      double max_value = 0.0;
      cv::minMaxLoc(view, nullptr, &max_value);
      int bits = mono16_bits ? std::max(8, std::min(16, *mono16_bits)) : 16;
      while (bits < 16 && max_value >= static_cast<double>(1 << bits)) ++bits;
      if (mono16_bits) *mono16_bits = bits;
      view.convertTo(*mono8, CV_8U, 255.0 / ((1 << bits) - 1));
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

void fillCodeReadingMsg(const CodeReadResult& result, CodeReading* msg) {
  msg->attempted = result.attempted;
  msg->skipped_because = result.skipped_because;
  msg->timed_out = result.timed_out;
  msg->node_id = result.node_id;
  for (const DecodedCode& code : result.codes) {
    Code c;
    c.payload = code.payload;
    c.accepted = code.accepted;
    c.refusal = code.refusal;
    c.node_id = code.node_id;
    c.cell = code.cell;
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
  for (const cv::Point2f& p : grid.peaks_px) {
    msg->grid_peaks_px.push_back(p.x);
    msg->grid_peaks_px.push_back(p.y);
  }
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
  for (std::size_t i = 0; i + 1 < msg.grid_peaks_px.size(); i += 2)
    grid.peaks_px.emplace_back(msg.grid_peaks_px[i], msg.grid_peaks_px[i + 1]);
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
