#include "ground_node_localization/sim/statistics.h"

#include <algorithm>
#include <cstdio>

#include <opencv2/imgproc.hpp>

#include "ground_node_localization/sim/datamatrix.h"

namespace ground_node_localization {
namespace sim {

DecodeOutcome decodeNodeRegion(const cv::Mat& image, const NodeInView& view, const NodeModel& model, int timeout_ms) {
  DecodeOutcome outcome;
  double u0 = 1e30, v0 = 1e30, u1 = -1e30, v1 = -1e30;
  for (const cv::Vec2d& c : view.sticker_corners)
    u0 = std::min(u0, c[0]), v0 = std::min(v0, c[1]), u1 = std::max(u1, c[0]), v1 = std::max(v1, c[1]);
  const double margin = 0.15 * std::max(u1 - u0, v1 - v0) + 4;
  const cv::Rect roi = cv::Rect(cv::Point(static_cast<int>(u0 - margin), static_cast<int>(v0 - margin)),
                                cv::Point(static_cast<int>(u1 + margin), static_cast<int>(v1 + margin))) &
                       cv::Rect(0, 0, image.cols, image.rows);
  if (roi.area() <= 0) return outcome;
  cv::Mat region = image(roi).clone();
  if (view.code_px < 3.0 * model.code_modules)
    cv::resize(region, region, cv::Size(), 2.0, 2.0, cv::INTER_CUBIC);
  const std::string prefix = model.payload(view.id, 0).substr(0, model.id_digits);
  for (const std::string& payload : decodeDataMatrix(region, timeout_ms, 2)) {
    const bool well_formed = static_cast<int>(payload.size()) == model.id_digits + 1 &&
                             std::all_of(payload.begin(), payload.end(), [](char c) { return c >= '0' && c <= '9'; });
    const bool ours = well_formed && payload.compare(0, model.id_digits, prefix) == 0 &&
                      payload.back() >= '1' && payload.back() <= '8';
    if (ours)
      outcome.decoded = true;
    else if (well_formed)
      outcome.misread = true;
    if (outcome.decoded) break;
  }
  return outcome;
}

void RunStatistics::addFrame(const std::vector<NodeInView>& whole_nodes, bool decoded, bool misread) {
  ++frames_;
  if (whole_nodes.empty()) return;
  ++frames_with_node_;
  frames_decoded_ += decoded ? 1 : 0;
  misreads_ += misread ? 1 : 0;
  for (const NodeInView& view : whole_nodes) {
    code_px_.push_back(view.code_px);
    blur_px_.push_back(view.blur_px);
  }
}

std::array<double, 3> RunStatistics::summary(std::vector<double> values) {
  if (values.empty()) return {0, 0, 0};
  std::sort(values.begin(), values.end());
  return {values[values.size() / 2], values.front(), values.back()};
}

std::string RunStatistics::line(const std::string& scenario) const {
  const auto code = codePx();
  const auto blur = blurPx();
  char buffer[512];
  std::snprintf(buffer, sizeof(buffer),
                "scenario %s: %d frames, %d with a whole node; code %.1f px (%.1f..%.1f), blur %.1f px (%.1f..%.1f); "
                "libdmtx decodes %d/%d = %.1f %% (%d misreads)",
                scenario.c_str(), frames_, frames_with_node_, code[0], code[1], code[2], blur[0], blur[1], blur[2],
                frames_decoded_, frames_with_node_, 100.0 * decodeFraction(), misreads_);
  return buffer;
}

}  // namespace sim
}  // namespace ground_node_localization
