// detect_image: runs the core pipeline on still images and prints one JSON object per image and
// line (shared/spec/interface.md, "Command-line tools").
//
//   detect_image --camera CAMERA.yaml --node-map NODES.yaml [--annotate DIR] IMAGE...
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iostream>
#include <string>
#include <vector>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "ground_node_localization/camera_model.h"
#include "ground_node_localization/node_map.h"
#include "ground_node_localization/pipeline.h"

using namespace ground_node_localization;

namespace {

const char* kUsage =
    "usage: detect_image --camera CAMERA.yaml --node-map NODES.yaml [--annotate DIR] IMAGE...\n"
    "\n"
    "Runs the ground node pipeline (node detection, blur gate, DataMatrix decoding, grid,\n"
    "orientation, pose) on still images and prints one JSON object per image and line:\n"
    "image, fix, reason, node_id, identified_by, orientation_by, payloads, rejected_payloads,\n"
    "points, reprojection_error_px, focus_measure, sharp, camera_in_node, camera_in_map, times_ms.\n"
    "\n"
    "  --camera FILE     ROS camera calibration YAML (plumb_bob or rational_polynomial)\n"
    "  --node-map FILE   node map YAML (ground-node.md)\n"
    "  --annotate DIR    also write DIR/<image name>.png showing ROI, clusters, grid, orientation, id\n"
    "  --paper-literal   the paper's variant: whole-frame undistortion, ORB on the full frame\n"
    "  --help            this text\n"
    "Images: mono8 or colour (converted to grey), 16-bit (scaled to 8 bits), of the calibrated size.\n";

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

}  // namespace

int main(int argc, char** argv) {
  std::string camera_path, map_path, annotate_dir;
  bool literal = false;
  std::vector<std::string> images;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    auto value = [&](std::string* out) {
      if (i + 1 >= argc) return false;
      *out = argv[++i];
      return true;
    };
    if (arg == "--help" || arg == "-h") {
      std::cout << kUsage;
      return 0;
    } else if (arg == "--camera") {
      if (!value(&camera_path)) return fail("--camera needs a file");
    } else if (arg == "--node-map") {
      if (!value(&map_path)) return fail("--node-map needs a file");
    } else if (arg == "--annotate") {
      if (!value(&annotate_dir)) return fail("--annotate needs a directory");
    } else if (arg == "--paper-literal") {
      literal = true;
    } else if (!arg.empty() && arg[0] == '-') {
      return fail("unknown option " + arg + " (see --help)");
    } else {
      images.push_back(arg);
    }
  }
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
    std::cout << detectionJson(path, result) << std::endl;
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
