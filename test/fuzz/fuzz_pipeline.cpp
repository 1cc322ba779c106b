// fuzz_pipeline: Pipeline::process (detector -> grid -> codes -> orientation -> PnP) on small
// images built from the fuzz bytes, with a valid 320 x 256 camera. An image is a grey floor with
// noise from the input and, when the input asks for it, the rendered reference node (real
// DataMatrix codes) warped by a perspective from the input, so that the later stages run too.
// Also the stages one by one as the nodelets chain them (CodeReader and PoseEstimator given a
// region from the input), the detect_image JSON and the annotated view. Nothing may throw, and
// every position reported must lie where the contract says.
#include <cmath>
#include <memory>

#include <opencv2/imgproc.hpp>

#include "fuzz_support.h"
#include "ground_node_localization/pipeline.h"

namespace gnl_fuzz {

using namespace ground_node_localization;

namespace {

constexpr int kWidthPx = 320;
constexpr int kHeightPx = 256;
const long long kNodeIds[] = {12345, 101, 4242, 7};

CameraModel fuzzCamera() {
  // The reference camera (1280 x 1024, fx 2400) scaled down by 4, with its lens distortion.
  CameraCalibration c;
  c.width = kWidthPx;
  c.height = kHeightPx;
  c.distortion_model = "plumb_bob";
  c.D = {-0.08, 0.06, 0.0004, -0.0003, 0.0};
  c.K = {600, 0, 160.3, 0, 601, 127.4, 0, 0, 1};
  return CameraModel(c);
}

const NodeMap& fuzzMap() {
  static const NodeMap map("map", 0.0, NodeModel(),
                           {{12345, 1.5, 3.0, 0.0}, {101, 3.0, 3.0, 1.5708}, {4242, 4.5, 3.0, -0.3}, {7, 0, 0, 0}});
  return map;
}

struct Fixture {
  CameraModel camera = fuzzCamera();
  std::unique_ptr<Pipeline> pipelines[3];
  std::unique_ptr<CodeReader> reader;
  std::unique_ptr<GridFinder> grid_finder;
  std::unique_ptr<PoseEstimator> estimator;
  cv::Mat references[4];  // one rendered node per id, 3 px per module

  Fixture() {
    PipelineParams defaults;
    defaults.detector.keep_keypoints = true;
    PipelineParams without_grid = defaults;
    without_grid.decode_without_grid = true;
    without_grid.reader.time_budget_ms = 3;  // a fuzz run, not a frame budget
    pipelines[0] = std::make_unique<Pipeline>(fuzzMap(), camera, defaults);
    pipelines[1] = std::make_unique<Pipeline>(fuzzMap(), camera, without_grid);
    pipelines[2] = std::make_unique<Pipeline>(fuzzMap(), camera, PipelineParams::paperLiteral());
    CodeReaderParams reader_params;
    reader_params.time_budget_ms = 3;
    reader = std::make_unique<CodeReader>(fuzzMap().model(), &fuzzMap(), reader_params);
    grid_finder = std::make_unique<GridFinder>(fuzzMap().model(), GridFinderParams());
    estimator = std::make_unique<PoseEstimator>(fuzzMap().model(), &fuzzMap(), PoseEstimatorParams());
    for (int i = 0; i < 4; ++i) references[i] = NodeDetector::renderReferenceNode(fuzzMap().model(), kNodeIds[i], 3.0);
  }
};

Fixture& fixture() {
  static Fixture f;
  return f;
}

// Floor and node from the input (see the file comment); `size` may differ from the camera's.
cv::Mat makeImage(ByteReader& in, cv::Size size) {
  const uint8_t floor = in.u8();
  const uint8_t noise = in.u8();
  cv::Mat image(size, CV_8UC1, cv::Scalar(floor));
  const uint8_t node = in.u8();
  if (node & 1) {
    const cv::Mat& reference = fixture().references[(node >> 1) & 3];
    const double side = reference.cols;
    // Where the reference's corners land: a square of 20 to 275 px about a centre in (or near)
    // the image, turned, with each corner moved by up to +-32 px (perspective).
    const double cx = in.u16() % (kWidthPx + 80) - 40.0, cy = in.u16() % (kHeightPx + 80) - 40.0;
    const double half = (20 + in.u8()) / 2.0;
    const double angle = in.u8() * (2 * M_PI / 256);
    cv::Point2f dst[4];
    for (int k = 0; k < 4; ++k) {
      const double a = angle + k * M_PI / 2 + M_PI / 4;
      dst[k] = cv::Point2f(static_cast<float>(cx + half * std::sqrt(2.0) * std::cos(a) + (in.u8() % 65 - 32)),
                           static_cast<float>(cy + half * std::sqrt(2.0) * std::sin(a) + (in.u8() % 65 - 32)));
    }
    const cv::Point2f src[4] = {{static_cast<float>(side), static_cast<float>(side)},
                                {0, static_cast<float>(side)},
                                {0, 0},
                                {static_cast<float>(side), 0}};
    const cv::Mat homography = cv::getPerspectiveTransform(src, dst);
    cv::warpPerspective(reference, image, homography, size, cv::INTER_LINEAR, cv::BORDER_TRANSPARENT);
    const int blur = in.u8() % 4;
    if (blur > 0) cv::GaussianBlur(image, image, cv::Size(0, 0), blur * 0.7);
  }
  // Noise: the rest of the input, tiled over the image, scaled by `noise`.
  const std::size_t n = in.remaining();
  const uint8_t* rest = in.rest();
  if (n > 0 && noise > 0) {
    std::size_t i = 0;
    for (int r = 0; r < image.rows; ++r) {
      uint8_t* row = image.ptr<uint8_t>(r);
      for (int c = 0; c < image.cols; ++c, ++i) {
        const int v = row[c] + ((rest[i % n] - 128) * noise) / 256;
        row[c] = static_cast<uint8_t>(std::max(0, std::min(255, v)));
      }
    }
  }
  return image;
}

bool inside(const cv::Point2f& p, const cv::Size& size, float margin) {
  return std::isfinite(p.x) && std::isfinite(p.y) && p.x >= -margin && p.y >= -margin && p.x <= size.width + margin &&
         p.y <= size.height + margin;
}

void checkPose(const PoseResult& pose, const cv::Size& size) {
  if (!pose.fix) return;
  GNL_FUZZ_CHECK(pose.camera_in_node.size() == 4, std::to_string(pose.camera_in_node.size()));
  GNL_FUZZ_CHECK(pose.node_id < 0 || fuzzMap().find(pose.node_id) != nullptr, std::to_string(pose.node_id));
  GNL_FUZZ_CHECK(pose.node_id < 0 || pose.camera_in_map.size() == 4, "");
  for (const Pose& p : pose.camera_in_node)
    for (int i = 0; i < 3; ++i) GNL_FUZZ_CHECK(std::isfinite(p.translation[i]), "");
  // The 9 cell centres of a fix are in the frame (a node at the border is refused before PnP).
  for (const cv::Point2f& p : pose.image_points) GNL_FUZZ_CHECK(inside(p, size, 1.0f), "image point outside");
}

}  // namespace

int fuzzPipeline(const uint8_t* data, std::size_t size) {
  Fixture& f = fixture();
  ByteReader in(data, size);
  const uint8_t mode = in.u8();
  const cv::Size camera_size(kWidthPx, kHeightPx);
  switch (mode % 8) {
    case 6: {  // an image of the wrong size or type: refused, not processed
      const cv::Size wrong(1 + in.u8() % 400, 1 + in.u8() % 300);
      cv::Mat image = makeImage(in, wrong);
      const PipelineResult result = f.pipelines[0]->process(image);
      GNL_FUZZ_CHECK(wrong == camera_size || result.reason == FailureReason::kBadImage, "");
      cv::Mat wrong_type;
      image.convertTo(wrong_type, CV_16U);
      GNL_FUZZ_CHECK(f.pipelines[0]->process(wrong_type).reason == FailureReason::kBadImage, "");
      return 0;
    }
    case 7: {  // the stages as the nodelets chain them, on a region from the input
      cv::Mat image = makeImage(in, camera_size);
      NodeRoi roi;
      const int x = in.u16() % kWidthPx, y = in.u16() % kHeightPx;
      roi.rect = cv::Rect(x, y, 1 + in.u16() % (kWidthPx - x), 1 + in.u16() % (kHeightPx - y));
      // Bit 7: any rectangle, as roiFromMsg makes one of a NodeRegion message (uint32 -> int).
      if (mode & 0x80)
        roi.rect = cv::Rect(static_cast<int>(in.u32()), static_cast<int>(in.u32()), static_cast<int>(in.u32()),
                            static_cast<int>(in.u32()));
      roi.centre = cv::Point2f(x + roi.rect.width / 2.0f, y + roi.rect.height / 2.0f);
      roi.sticker_px = in.u16() % 400;
      roi.min_code_px = in.u8() % 100;
      roi.max_code_px = roi.min_code_px + in.u8() % 100;
      roi.feature_count = in.u8();
      roi.sharp = in.u8() & 1;
      roi.at_border = in.u8() & 1;
      const NodeGrid grid = f.grid_finder->find(image, roi, f.camera);
      CodeReadResult codes = f.reader->read(image, roi, grid.found ? &grid : nullptr);
      for (const DecodedCode& c : codes.codes)
        GNL_FUZZ_CHECK(!c.accepted || fuzzMap().find(c.node_id) != nullptr, c.payload);
      // A region that misses the image (computed here without int overflow) gives nothing.
      const cv::Rect& r = roi.rect;
      const bool misses = r.width <= 0 || r.height <= 0 || static_cast<long long>(r.x) + r.width <= 0 ||
                          static_cast<long long>(r.y) + r.height <= 0 || r.x >= kWidthPx || r.y >= kHeightPx;
      if (misses) {
        GNL_FUZZ_CHECK(!grid.found, "a grid outside the image");
        GNL_FUZZ_CHECK(codes.skipped_because == "no_roi", codes.skipped_because);
      }
      const PoseResult pose = f.estimator->estimate(image, f.camera, grid, &codes);
      checkPose(pose, camera_size);
      return 0;
    }
    default:
      break;
  }
  Pipeline& pipeline = *f.pipelines[mode % 3];
  cv::Mat image = makeImage(in, camera_size);
  if (mode & 8) cv::cvtColor(image, image, cv::COLOR_GRAY2BGR);  // bgr8 is converted
  const PipelineResult result = pipeline.process(image);
  // GNL_FUZZ_VERBOSE=1: what each input reached (to check that the seeds get past the detector).
  static const bool verbose = std::getenv("GNL_FUZZ_VERBOSE") != nullptr;
  if (verbose)
    std::cerr << "pipeline " << mode % 3 << ": found " << result.detection.found << ", codes "
              << result.codes.codes.size() << ", fix " << result.fix << ", node " << result.pose.node_id << ", "
              << reasonName(result.reason) << " " << result.detail << std::endl;
  if (result.detection.found) {
    const cv::Rect& r = result.detection.roi.rect;
    GNL_FUZZ_CHECK((r & cv::Rect(0, 0, kWidthPx, kHeightPx)) == r, "the ROI is clipped to the image");
  }
  for (const cv::Point2f& p : result.detection.keypoints_px) GNL_FUZZ_CHECK(inside(p, camera_size, 1.0f), "keypoint");
  checkPose(result.pose, camera_size);
  GNL_FUZZ_CHECK(result.fix == result.pose.fix, "");
  const std::string json = detectionJson("fuzz.png", result);
  GNL_FUZZ_CHECK(!json.empty() && json.front() == '{' && json.back() == '}', json);
  const cv::Mat view = annotate(image, result);
  GNL_FUZZ_CHECK(view.size() == image.size() && view.type() == CV_8UC3, "");
  return 0;
}

}  // namespace gnl_fuzz

GNL_FUZZ_ENTRY(fuzzPipeline)
