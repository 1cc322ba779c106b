// detect_image: runs the core pipeline on still images and prints one JSON object per image and
// line (shared/spec/interface.md, "Command-line tools").
//
//   detect_image --camera CAMERA.yaml --node-map NODES.yaml [--annotate DIR] IMAGE...
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iostream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "ground_node_localization/camera_model.h"
#include "ground_node_localization/node_map.h"
#include "ground_node_localization/pipeline.h"
#include "tool_options.h"
#include "tool_json.h"

using namespace ground_node_localization;

namespace {

const char* kUsage =
    "usage: detect_image --camera CAMERA.yaml --node-map NODES.yaml [--annotate DIR] IMAGE...\n"
    "\n"
    "Runs the ground node pipeline (node detection, blur gate, DataMatrix decoding, grid,\n"
    "orientation, pose) on still images and prints one JSON object per image and line:\n"
    "image, fix, reason, node_id, identified_by, orientation_by, payloads, rejected_payloads,\n"
    "points, reprojection_error_px, focus_measure, sharp, camera_in_node, camera_in_map, times_ms.\n";

const char* kEpilog =
    "\nImages: mono8 or colour (converted to grey), 16-bit (scaled to 8 bits), of the calibrated size.\n";

int fail(const std::string& reason) {
  std::cerr << "detect_image: " << reason << "\n";
  return 2;
}

std::string baseName(const std::string& path) {
  const std::size_t slash = path.find_last_of('/');
  std::string name = slash == std::string::npos ? path : path.substr(slash + 1);
  const std::size_t dot = name.find_last_of('.');
  return dot == std::string::npos ? name : name.substr(0, dot);
}

// Keys in the order of interface.md.
using Json = ground_node_localization::OrderedJson;

// A number with `digits` significant digits (the output stays short), null when it is not finite.
Json number(double v, int digits) {
  if (!std::isfinite(v)) return nullptr;
  char buffer[64];
  std::snprintf(buffer, sizeof(buffer), "%.*g", digits, v);
  return std::strtod(buffer, nullptr);
}

Json poseJson(const Pose& pose) {
  const cv::Vec4d q = pose.quaternionXyzw();
  return {{"x", number(pose.translation[0], 7)}, {"y", number(pose.translation[1], 7)},
          {"z", number(pose.translation[2], 7)}, {"qx", number(q[0], 7)}, {"qy", number(q[1], 7)},
          {"qz", number(q[2], 7)}, {"qw", number(q[3], 7)}};
}

// interface.md, "Command-line tools": the object of one image (the same fields as the core's detectionJson(),
// which the fuzz harness checks; here built with nlohmann-json: valid UTF-8, null for NaN).
Json detectionObject(const std::string& image_name, const PipelineResult& result) {
  const PoseResult& pose = result.pose;
  Json j = Json::object();
  j["image"] = image_name;
  j["fix"] = result.fix;
  j["reason"] = reasonName(result.reason);
  j["node_id"] = result.fix && pose.node_id >= 0 ? Json(pose.node_id) : Json(nullptr);
  j["identified_by"] = result.fix ? identificationName(pose.identified_by) : "none";
  j["orientation_by"] = result.fix ? orientationName(pose.oriented_by) : "ambiguous";
  // Accepted and refused payloads: after the grid checks when there is a grid, else as read.
  std::vector<std::string> accepted, refused;
  if (pose.accepted_codes.size() + pose.refused_codes.size() > 0) {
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
  j["payloads"] = accepted;
  j["rejected_payloads"] = refused;
  j["points"] = Json::array();
  if (result.fix)
    for (int i = 0; i < 9; ++i)
      j["points"].push_back({number(pose.image_points[i].x, 7), number(pose.image_points[i].y, 7)});
  j["reprojection_error_px"] = result.fix ? number(pose.reprojection_error_px, 4) : Json(nullptr);
  j["focus_measure"] = result.detection.found ? number(result.detection.roi.focus_measure, 6) : Json(nullptr);
  j["sharp"] = result.detection.found && result.detection.roi.sharp;
  j["camera_in_node"] = Json::array();
  if (result.fix)
    for (const Pose& p : pose.camera_in_node) j["camera_in_node"].push_back(poseJson(p));
  if (result.fix && !pose.camera_in_map.empty()) {
    j["camera_in_map"] = Json::array();
    for (const Pose& p : pose.camera_in_map) j["camera_in_map"].push_back(poseJson(p));
  } else {
    j["camera_in_map"] = nullptr;
  }
  j["times_ms"] = Json::object();
  for (const auto& t : result.times) j["times_ms"][t.name] = number(t.ms, 4);
  return j;
}

}  // namespace

int main(int argc, char** argv) {
  namespace po = tool_options::po;
  std::string camera_path, map_path, annotate_dir;
  bool literal = false;
  std::vector<std::string> images;
  po::options_description options("options", 120);
  options.add_options()
      ("camera", po::value(&camera_path)->value_name("FILE"),
       "ROS camera calibration YAML (plumb_bob or rational_polynomial)")
      ("node-map", po::value(&map_path)->value_name("FILE"), "node map YAML (ground-node.md)")
      ("annotate", po::value(&annotate_dir)->value_name("DIR"),
       "also write DIR/<image name>.png showing ROI, clusters, grid, orientation, id")
      ("paper-literal", po::bool_switch(&literal),
       "the paper's variant: whole-frame undistortion, ORB on the full frame");
  po::options_description hidden;
  hidden.add_options()("image", po::value(&images));
  po::positional_options_description positional;
  positional.add("image", -1);
  tool_options::parseOrExit("detect_image", argc, argv, options, hidden, positional, kUsage, kEpilog);
  if (camera_path.empty()) return fail("missing --camera CAMERA.yaml (see --help)");
  if (map_path.empty()) return fail("missing --node-map NODES.yaml (see --help)");
  if (images.empty()) return fail("no IMAGE given (see --help)");
  CameraModel camera;
  NodeMap node_map;
  try {
    camera = CameraModel(loadCameraCalibrationYaml(camera_path));
    node_map = NodeMap::loadFile(map_path);
  } catch (const std::exception& e) {
    return fail(e.what());
  }
  PipelineParams params = literal ? PipelineParams::paperLiteral() : PipelineParams();
  params.detector.keep_keypoints = !annotate_dir.empty();
  std::unique_ptr<Pipeline> pipeline;
  try {
    pipeline = std::make_unique<Pipeline>(node_map, camera, params);
  } catch (const std::exception& e) {
    return fail(e.what());
  }
  for (const std::string& path : images) {
    if (!std::ifstream(path).good()) return fail(path + ": cannot read the image");  // before OpenCV warns
    cv::Mat raw = cv::imread(path, cv::IMREAD_UNCHANGED);
    if (raw.empty()) return fail(path + ": cannot read the image");
    cv::Mat gray;
    if (raw.depth() == CV_16U) raw.convertTo(raw, CV_8U, 1.0 / 256.0);
    if (raw.depth() != CV_8U) return fail(path + ": unsupported pixel depth");
    if (raw.channels() == 1) gray = raw;
    else if (raw.channels() == 3) cv::cvtColor(raw, gray, cv::COLOR_BGR2GRAY);
    else if (raw.channels() == 4) cv::cvtColor(raw, gray, cv::COLOR_BGRA2GRAY);
    else return fail(path + ": unsupported channel count");
    if (gray.size() != camera.imageSize())
      return fail(path + ": image is " + std::to_string(gray.cols) + " x " + std::to_string(gray.rows) +
                  ", the calibration is " + std::to_string(camera.imageSize().width) + " x " +
                  std::to_string(camera.imageSize().height));
    const PipelineResult result = pipeline->process(gray);
    // Valid UTF-8 whatever a payload holds (invalid bytes become U+FFFD); NaN is null.
    std::cout << detectionObject(path, result).dump(-1, ' ', false, Json::error_handler_t::replace)
              << std::endl;
    if (!annotate_dir.empty()) {
      const std::string out = annotate_dir + "/" + baseName(path) + ".png";
      bool written = false;
      try {
        written = cv::imwrite(out, annotate(gray, result));
      } catch (const cv::Exception&) {
        written = false;
      }
      if (!written) return fail(out + ": cannot write the annotated image");
    }
  }
  return 0;
}
