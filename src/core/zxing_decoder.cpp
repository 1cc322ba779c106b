#include "ground_node_localization/zxing_decoder.h"

#include <algorithm>

#ifdef GROUND_NODE_LOCALIZATION_HAVE_ZXING
#define ZX_USE_UTF8 1  // zxing-cpp 1.4: Result::text() as std::string (silences its transition note)
#include <ZXing/ReadBarcode.h>
#endif

#include "ground_node_localization/pipeline_types.h"

namespace ground_node_localization {

bool zxingAvailable() {
#ifdef GROUND_NODE_LOCALIZATION_HAVE_ZXING
  return true;
#else
  return false;
#endif
}

std::vector<RawCode> zxingDecodeDataMatrix(const cv::Mat& image_mono8, const ZXingOptions& options) {
  std::vector<RawCode> codes;
#ifdef GROUND_NODE_LOCALIZATION_HAVE_ZXING
  if (image_mono8.empty() || image_mono8.type() != CV_8UC1) return codes;
  const ZXing::ImageView view(image_mono8.ptr<std::uint8_t>(0), image_mono8.cols, image_mono8.rows,
                              ZXing::ImageFormat::Lum, static_cast<int>(image_mono8.step[0]));
  ZXing::DecodeHints hints;
  hints.setFormats(ZXing::BarcodeFormat::DataMatrix);
  hints.setTryHarder(options.try_harder);
  hints.setTryRotate(options.try_rotate);
  hints.setTryDownscale(false);
  hints.setIsPure(options.is_pure);
  hints.setMaxNumberOfSymbols(static_cast<std::uint8_t>(std::clamp(options.max_codes, 1, 255)));
  for (const ZXing::Result& result : ZXing::ReadBarcodes(view, hints)) {
    if (!result.isValid() || result.format() != ZXing::BarcodeFormat::DataMatrix) continue;
    RawCode code;
    const auto& bytes = result.bytes();
    code.payload.assign(bytes.begin(), bytes.end());
    // zxing's position is the symbol's own top-left, top-right, bottom-right, bottom-left (the
    // finder L is the symbol's left and bottom edges), in image pixels: the L's corner is its
    // bottom-left, the bottom arm ends bottom-right, the left arm ends top-left.
    const ZXing::Position& p = result.position();
    const auto point = [](const ZXing::PointI& q) { return cv::Point2f(static_cast<float>(q.x), static_cast<float>(q.y)); };
    code.corners = {point(p.bottomLeft()), point(p.bottomRight()), point(p.topRight()), point(p.topLeft())};
    codes.push_back(code);
    if (static_cast<int>(codes.size()) >= options.max_codes) break;
  }
#else
  (void)image_mono8;
  (void)options;
#endif
  return codes;
}

std::vector<RawCode> ZXingCodeDecoder::decode(const cv::Mat& image_mono8, const DecodeRequest& request,
                                              bool* timed_out) {
  Stopwatch stopwatch;
  ZXingOptions options = options_;
  options.max_codes = std::max(1, request.max_codes);
  std::vector<RawCode> codes = zxingDecodeDataMatrix(image_mono8, options);
  if (timed_out) *timed_out = request.time_budget_ms > 0 && stopwatch.elapsedMs() > request.time_budget_ms;
  return codes;
}

}  // namespace ground_node_localization
