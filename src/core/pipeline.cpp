#include "ground_node_localization/pipeline.h"

#include <cmath>
#include <cstdio>
#include <sstream>
#include <stdexcept>

#include <opencv2/imgproc.hpp>

namespace ground_node_localization {

namespace {

double sumTimes(const StageTimes& times) {
  double total = 0;
  for (const auto& t : times) total += t.ms;
  return total;
}

std::string jsonString(const std::string& s) {
  std::string out = "\"";
  for (unsigned char ch : s) {
    switch (ch) {
      case '"': out += "\\\""; break;
      case '\\': out += "\\\\"; break;
      case '\n': out += "\\n"; break;
      case '\t': out += "\\t"; break;
      default:
        if (ch < 0x20) {
          char buffer[8];
          std::snprintf(buffer, sizeof(buffer), "\\u%04x", ch);
          out += buffer;
        } else {
          out += static_cast<char>(ch);
        }
    }
  }
  return out + "\"";
}

std::string jsonNumber(double v, int precision = 6) {
  if (!std::isfinite(v)) return "null";
  char buffer[64];
  std::snprintf(buffer, sizeof(buffer), "%.*g", precision, v);
  return buffer;
}

std::string jsonPose(const Pose& pose) {
  const cv::Vec4d q = pose.quaternionXyzw();
  std::ostringstream out;
  out << "{\"x\": " << jsonNumber(pose.translation[0], 7) << ", \"y\": " << jsonNumber(pose.translation[1], 7)
      << ", \"z\": " << jsonNumber(pose.translation[2], 7) << ", \"qx\": " << jsonNumber(q[0], 7)
      << ", \"qy\": " << jsonNumber(q[1], 7) << ", \"qz\": " << jsonNumber(q[2], 7) << ", \"qw\": " << jsonNumber(q[3], 7)
      << "}";
  return out.str();
}

std::string jsonStrings(const std::vector<std::string>& values) {
  std::string out = "[";
  for (std::size_t i = 0; i < values.size(); ++i) out += (i ? ", " : "") + jsonString(values[i]);
  return out + "]";
}

}  // namespace

const char* foundByName(FoundBy found_by) {
  switch (found_by) {
    case FoundBy::kSearch: return "search";
    case FoundBy::kTracking: return "tracking";
    default: return "none";
  }
}

PipelineParams PipelineParams::paperLiteral() {
  PipelineParams params;
  params.undistort_full_frame = true;
  params.detector.decimation = 1;
  params.detector.reference_squeeze = 0.0;  // one top-view reference, as in the paper
  params.detector.bright_square_fallback = false;
  params.grid.refine_edges = false;
  params.detector.orb_max_features = 2000;
  params.detector.orb_levels = 4;
  params.reader.match.enabled = false;  // the paper names a node by its decoded codes or the odometry only
  return params;
}

std::string PipelineParams::validate() const {
  std::string why = detector.validate();
  if (!why.empty()) return "detector." + why;
  why = grid.validate();
  if (!why.empty()) return "grid." + why;
  why = reader.validate();
  if (!why.empty()) return "reader." + why;
  why = estimator.validate();
  if (!why.empty()) return "estimator." + why;
  why = tracker.validate();
  if (!why.empty()) return "tracker." + why;
  return "";
}

Pipeline::Pipeline(const NodeMap& node_map, const CameraModel& camera, const PipelineParams& params,
                   const cv::Mat& reference_mono8)
    : node_map_(node_map),
      camera_(camera),
      params_(params),
      detector_(node_map_.model(), params.detector, reference_mono8),
      grid_finder_(node_map_.model(), params.grid),
      reader_(node_map_.model(), &node_map_, params.reader),
      estimator_(node_map_.model(), &node_map_, params.estimator) {
  const std::string why = params.validate();
  if (!why.empty()) throw std::invalid_argument("pipeline parameters: " + why);
  if (!camera.valid()) throw std::invalid_argument("pipeline: no valid camera model");
  working_camera_ = params.undistort_full_frame ? camera_.undistortedModel() : camera_;
}

PipelineResult Pipeline::process(const cv::Mat& input, const TrackPrediction* prediction, bool odometry_names_nodes) {
  PipelineResult result;
  Stopwatch total;
  Stopwatch lap;
  cv::Mat gray;
  if (input.type() == CV_8UC3) cv::cvtColor(input, gray, cv::COLOR_BGR2GRAY);
  else gray = input;
  if (gray.empty() || gray.type() != CV_8UC1 || gray.size() != camera_.imageSize()) {
    result.reason = FailureReason::kBadImage;
    result.detail = "need a mono8 image of the calibrated size " + std::to_string(camera_.imageSize().width) + " x " +
                    std::to_string(camera_.imageSize().height);
    result.times.push_back({"total", total.elapsedMs()});
    return result;
  }
  const cv::Mat* frame = &gray;
  if (params_.undistort_full_frame) {
    camera_.undistortImage(gray, &undistorted_);
    frame = &undistorted_;
    result.times.push_back({"undistort", lap.lapMs()});
  }
  NodeGrid grid;
  bool tracked = false;
  if (prediction && params_.undistort_full_frame) {
    result.tracking_reason = "literal_variant";
  } else if (prediction && !prediction->valid) {
    result.tracking_reason = prediction->reason;
  } else if (prediction && !params_.tracker.enabled) {
    result.tracking_reason = "disabled";
  } else if (prediction) {
    // Verification instead of search: the predicted node, in its window, seeded with its lattice.
    const PredictedNode& target = *prediction->targetNode();
    result.predicted_node_id = target.node_id;
    result.detection.found = true;
    result.detection.roi = roiFromPrediction(*frame, target, node_map_.model(), params_.detector, params_.tracker);
    result.times.push_back({"predict_roi", lap.lapMs()});
    const GridPrediction grid_prediction = gridPredictionOf(target, params_.tracker);
    grid = verifyPredictedNode(grid_finder_, *frame, grid_prediction, target, params_.tracker, working_camera_);
    tracked = grid.found;
    result.times.insert(result.times.end(), grid.times.begin(), grid.times.end());
    lap.lapMs();  // verification timed its own stages (above)
    if (!tracked)
      result.tracking_reason = "verification_failed: " + std::string(reasonName(grid.reason)) + " (" + grid.detail + ")";
  }
  if (tracked) {
    result.found_by = FoundBy::kTracking;
  } else if (!prediction || result.tracking_reason.rfind("verification_failed", 0) != 0 || params_.tracker.search_on_miss) {
    result.detection = detector_.detect(*frame, working_camera_);
    result.times.push_back({"detect", lap.lapMs()});
    if (result.detection.found) {
      result.found_by = FoundBy::kSearch;
      grid = grid_finder_.find(*frame, result.detection.roi, working_camera_);
      result.times.push_back({"grid", lap.lapMs()});
    }
  }
  std::vector<OtherNodeGrid> others;  // several nodes in view: the other predicted nodes, verified
  if (tracked) {
    for (int index : jointNodeIndices(*prediction, frame->size(), params_.tracker)) {
      const PredictedNode& node = prediction->nodes[static_cast<std::size_t>(index)];
      NodeGrid other = grid_finder_.verify(*frame, gridPredictionOf(node, params_.tracker), working_camera_);
      if (other.found && gridMatchesPrediction(other, node, params_.tracker)) others.push_back({node.node_id, other});
    }
    if (!others.empty()) result.times.push_back({"verify_joint", lap.lapMs()});
  }
  if (result.detection.found) {
    // Grid first, so that the codes are decoded cell by cell. Without a grid there is no fix and
    // a payload could not be checked against its position, so the ROI-wide search (the nodelets'
    // CodeReader without a grid) is skipped unless decode_without_grid asks for it.
    if (grid.found || params_.decode_without_grid) {
      // Codes that do not decode are matched against the map where nothing else names the node, or
      // where the track's name rests on an unconfirmed start (CodeReader::read).
      const bool identity_unknown = (!tracked && !odometry_names_nodes &&
                                     (!prediction || identityNeedsCodes(result.tracking_reason))) ||
                                    (prediction && prediction->identity_unconfirmed);
      result.codes = reader_.read(*frame, result.detection.roi, grid.found ? &grid : nullptr, identity_unknown,
                                  tracked ? result.predicted_node_id : -1);
    } else {
      result.codes.skipped_because = "no_grid";
    }
    result.times.push_back({"decode", lap.lapMs()});
    result.pose = others.empty() ? estimator_.estimate(*frame, working_camera_, grid, &result.codes)
                                 : estimator_.estimateJoint(*frame, working_camera_, grid, result.predicted_node_id,
                                                            others, params_.survey, &result.codes);
    for (const auto& t : result.pose.times) result.times.push_back(t);
    lap.lapMs();
    result.fix = result.pose.fix;
    result.reason = result.pose.reason;
    result.detail = result.pose.detail;
  } else {
    result.reason = result.detection.reason;
    result.detail = result.detection.detail;
  }
  if (params_.undistort_full_frame) {
    // Back to raw pixels: ideal pixel -> normalized -> distorted.
    auto to_raw = [&](std::vector<cv::Point2f*> points) {
      std::vector<cv::Point2d> normalized;
      const cv::Matx33d& k = camera_.cameraMatrix();
      for (auto* p : points) normalized.emplace_back((p->x - k(0, 2)) / k(0, 0), (p->y - k(1, 2)) / k(1, 1));
      const auto raw = camera_.distortNormalized(normalized);
      for (std::size_t i = 0; i < points.size(); ++i) *points[i] = cv::Point2f(raw[i]);
    };
    std::vector<cv::Point2f*> points;
    if (result.pose.fix)
      for (auto& p : result.pose.image_points) points.push_back(&p);
    for (auto& p : result.pose.grid.peaks_px) points.push_back(&p);
    for (auto& p : result.detection.keypoints_px) points.push_back(&p);
    for (auto* list : {&result.codes.codes, &result.pose.accepted_codes, &result.pose.refused_codes})
      for (auto& c : *list) {
        for (auto& p : c.corners) points.push_back(&p);
        points.push_back(&c.centre);
      }
    to_raw(points);
  }
  result.total_ms = total.elapsedMs();
  result.times.push_back({"total", result.total_ms});
  (void)sumTimes;
  return result;
}

std::string detectionJson(const std::string& image_name, const PipelineResult& result) {
  const PoseResult& pose = result.pose;
  std::ostringstream out;
  out << "{\"image\": " << jsonString(image_name) << ", \"fix\": " << (result.fix ? "true" : "false")
      << ", \"reason\": " << jsonString(reasonName(result.reason));
  out << ", \"node_id\": " << (result.fix && pose.node_id >= 0 ? std::to_string(pose.node_id) : "null");
  out << ", \"identified_by\": " << jsonString(result.fix ? identificationName(pose.identified_by) : "none");
  out << ", \"orientation_by\": " << jsonString(result.fix ? orientationName(pose.oriented_by) : "ambiguous");
  // Accepted and refused payloads: after the grid checks when there is a grid, else as read.
  std::vector<std::string> accepted, refused;
  if (result.pose.accepted_codes.size() + result.pose.refused_codes.size() > 0) {
    for (const auto& c : pose.accepted_codes) accepted.push_back(c.payload);
    for (const auto& c : pose.refused_codes) refused.push_back(c.payload);
  } else {
    accepted = result.codes.acceptedPayloads();
    refused = result.codes.refusedPayloads();
  }
  if (!result.fix) {  // without a grid nothing is confirmed: a payload alone never identifies
    refused.insert(refused.end(), accepted.begin(), accepted.end());
    accepted.clear();
  }
  out << ", \"payloads\": " << jsonStrings(accepted) << ", \"rejected_payloads\": " << jsonStrings(refused);
  out << ", \"points\": [";
  if (result.fix)
    for (int i = 0; i < 9; ++i)
      out << (i ? ", " : "") << "[" << jsonNumber(pose.image_points[i].x, 7) << ", "
          << jsonNumber(pose.image_points[i].y, 7) << "]";
  out << "]";
  out << ", \"reprojection_error_px\": " << (result.fix ? jsonNumber(pose.reprojection_error_px, 4) : "null");
  out << ", \"focus_measure\": "
      << (result.detection.found ? jsonNumber(result.detection.roi.focus_measure, 6) : "null");
  out << ", \"sharp\": " << (result.detection.found && result.detection.roi.sharp ? "true" : "false");
  out << ", \"camera_in_node\": [";
  if (result.fix)
    for (std::size_t i = 0; i < pose.camera_in_node.size(); ++i) out << (i ? ", " : "") << jsonPose(pose.camera_in_node[i]);
  out << "]";
  out << ", \"camera_in_map\": ";
  if (result.fix && !pose.camera_in_map.empty()) {
    out << "[";
    for (std::size_t i = 0; i < pose.camera_in_map.size(); ++i) out << (i ? ", " : "") << jsonPose(pose.camera_in_map[i]);
    out << "]";
  } else {
    out << "null";
  }
  out << ", \"times_ms\": {";
  for (std::size_t i = 0; i < result.times.size(); ++i)
    out << (i ? ", " : "") << jsonString(result.times[i].name) << ": " << jsonNumber(result.times[i].ms, 4);
  out << "}}";
  return out.str();
}

cv::Mat annotate(const cv::Mat& image, const PipelineResult& result) {
  cv::Mat out;
  if (image.channels() == 1) cv::cvtColor(image, out, cv::COLOR_GRAY2BGR);
  else out = image.clone();
  const cv::Scalar cluster_colours[3] = {{0, 255, 255}, {255, 128, 0}, {255, 0, 255}};
  const auto& det = result.detection;
  for (std::size_t i = 0; i < det.keypoints_px.size(); ++i) {
    const int c = i < det.keypoint_cluster.size() ? std::max(0, det.keypoint_cluster[i]) % 3 : 0;
    cv::circle(out, det.keypoints_px[i], 3, cluster_colours[c], 1, cv::LINE_AA);
  }
  for (std::size_t i = 0; i < det.roi.clusters.size(); ++i) {
    const auto& c = det.roi.clusters[i];
    cv::circle(out, c.centre, std::max(4, static_cast<int>(c.rms_radius_px)), cluster_colours[i % 3], 2, cv::LINE_AA);
  }
  if (det.roi.rect.area() > 0)
    cv::rectangle(out, det.roi.rect, det.roi.sharp ? cv::Scalar(0, 200, 0) : cv::Scalar(0, 140, 255), 2);
  for (const auto& p : result.pose.grid.peaks_px) cv::drawMarker(out, p, {128, 128, 128}, cv::MARKER_CROSS, 6, 1);
  bool named_by_matched_codes = false;
  for (const auto& c : result.pose.accepted_codes) {
    // A decoded code's outline is green, a matched one's (CodeMatcher) cyan.
    const cv::Scalar outline = c.matched ? cv::Scalar(255, 255, 0) : cv::Scalar(0, 255, 0);
    named_by_matched_codes = named_by_matched_codes || c.matched;
    for (int i = 0; i < 4; ++i) cv::line(out, c.corners[i], c.corners[(i + 1) % 4], outline, 1, cv::LINE_AA);
    cv::line(out, c.corners[0], c.corners[1], {0, 0, 255}, 2, cv::LINE_AA);  // finder L: +x red
    cv::line(out, c.corners[0], c.corners[3], {0, 255, 0}, 2, cv::LINE_AA);  // +y green
  }
  for (const auto& c : result.pose.refused_codes)
    for (int i = 0; i < 4; ++i) cv::line(out, c.corners[i], c.corners[(i + 1) % 4], {0, 0, 255}, 1, cv::LINE_AA);
  std::string label;
  if (result.fix) {
    const auto& pts = result.pose.image_points;
    for (int i = 0; i < 9; ++i) {
      cv::circle(out, pts[i], 4, i == 0 ? cv::Scalar(0, 0, 255) : cv::Scalar(0, 255, 0), 2, cv::LINE_AA);
      cv::putText(out, std::to_string(i), pts[i] + cv::Point2f(5, -5), cv::FONT_HERSHEY_SIMPLEX, 0.4, {0, 255, 0}, 1);
    }
    cv::arrowedLine(out, pts[4], pts[4] + (pts[5] - pts[3]), {0, 0, 255}, 2, cv::LINE_AA, 0, 0.2);  // node +x
    cv::arrowedLine(out, pts[4], pts[4] + (pts[1] - pts[7]), {0, 255, 0}, 2, cv::LINE_AA, 0, 0.2);  // node +y
    label = std::string("fix, id ") + (result.pose.node_id >= 0 ? std::to_string(result.pose.node_id) : "?") +
            (named_by_matched_codes && result.pose.node_id >= 0 ? " (codes matched)" : "") + ", oriented by " + orientationName(result.pose.oriented_by) + ", rms " +
            jsonNumber(result.pose.reprojection_error_px, 3) + " px";
  } else {
    label = std::string("no fix: ") + reasonName(result.reason);
  }
  label += ", focus " + jsonNumber(det.roi.focus_measure, 4) + (det.roi.sharp ? " sharp" : " blurred") + ", " +
           jsonNumber(result.total_ms, 3) + " ms";
  cv::putText(out, label, {10, 30}, cv::FONT_HERSHEY_SIMPLEX, 0.8, {0, 0, 0}, 4, cv::LINE_AA);
  cv::putText(out, label, {10, 30}, cv::FONT_HERSHEY_SIMPLEX, 0.8, {255, 255, 255}, 1, cv::LINE_AA);
  return out;
}

}  // namespace ground_node_localization
