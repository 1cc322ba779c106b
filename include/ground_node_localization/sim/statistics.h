// How hard a simulated run is: code sizes, blur, and what libdmtx reads when handed the true
// region around each node (ROS-free).
#pragma once

#include <array>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "ground_node_localization/node_model.h"
#include "ground_node_localization/sim/renderer.h"

namespace ground_node_localization {
namespace sim {

struct DecodeOutcome {
  bool decoded = false;  ///< at least one payload of this node read
  bool misread = false;  ///< a well-formed payload of another node read
};

/// libdmtx on the true region of `view` (the sticker's bounding box plus a margin), upscaled 2x
/// when the codes are small (libdmtx wants about 3 px per module), within about `timeout_ms`.
DecodeOutcome decodeNodeRegion(const cv::Mat& image, const NodeInView& view, const NodeModel& model, int timeout_ms);

class RunStatistics {
 public:
  /// One frame: every whole node's code size and blur; whether any whole node decoded.
  void addFrame(const std::vector<NodeInView>& whole_nodes, bool decoded, bool misread);

  int frames() const { return frames_; }
  int framesWithNode() const { return frames_with_node_; }
  int framesDecoded() const { return frames_decoded_; }
  int misreads() const { return misreads_; }
  double decodeFraction() const {
    return frames_with_node_ ? static_cast<double>(frames_decoded_) / frames_with_node_ : 0.0;
  }
  /// Median, min and max of the code sides / blurs of all whole-node views (0 when none).
  std::array<double, 3> codePx() const { return summary(code_px_); }
  std::array<double, 3> blurPx() const { return summary(blur_px_); }
  /// "scenario mixed: 900 frames, 212 with a whole node; code 21.3 px (12.0..33.1), blur 14.2 px
  /// (0.8..41.0); libdmtx decodes 41/212 = 19.3 % (2 misreads)".
  std::string line(const std::string& scenario) const;

 private:
  static std::array<double, 3> summary(std::vector<double> values);
  int frames_ = 0, frames_with_node_ = 0, frames_decoded_ = 0, misreads_ = 0;
  std::vector<double> code_px_, blur_px_;
};

}  // namespace sim
}  // namespace ground_node_localization
