// zxing-cpp DataMatrix decoding of one image (a code cell's crop or a region of interest),
// ROS-free, as an alternative to libdmtx behind CodeDecoder (code_reader.h). CodeReader uses it
// when CodeReaderParams::decoder_backend is zxing (cfg/CodeReader.cfg `decoder_backend`), on cell
// patches of zxing_module_px pixels per module; benchmark_peers measures both backends on the
// same crops and, with --decoder zxing, through the full pipeline.
//
// Compiled into the core library only when CMake finds zxing-cpp (Debian: libzxing-dev, CMake
// package ZXing); then zxingAvailable() is true (the core's own compile definition
// GROUND_NODE_LOCALIZATION_HAVE_ZXING is private to it). Without it the functions exist and return nothing.
//
// Differences from the libdmtx back end: zxing-cpp (1.4) has no time limit, so
// DecodeRequest::time_budget_ms is not enforced (timed_out is set after the fact when the call
// overran it); the edge-length range, scan gap, square deviation and edge threshold do not
// apply. Corners come in the RawCode convention ([0] the finder L's corner, [1] the end of its
// bottom arm, [2] the opposite corner, [3] the end of its left arm), in the image's pixels
// (y down), at zxing's integer precision.
#pragma once

#include <vector>

#include <opencv2/core.hpp>

#include "ground_node_localization/code_reader.h"

namespace ground_node_localization {

struct ZXingOptions {
  bool try_harder = true;   ///< zxing's tryHarder (more scan lines, slower)
  bool try_rotate = true;   ///< zxing's tryRotate (also searches the image turned 90 degrees)
  bool is_pure = false;     ///< the image is only the symbol, axis-aligned, with a quiet zone (fast path)
  int max_codes = 1;        ///< stop after this many symbols (1..255)
};

/// True when the core was built with zxing-cpp.
bool zxingAvailable();

/// DataMatrix symbols (only that format) in `image_mono8` (CV_8UC1, any step: a view into a larger
/// buffer is read in place). Empty when nothing is found, the image is not mono8, or zxing is absent.
std::vector<RawCode> zxingDecodeDataMatrix(const cv::Mat& image_mono8, const ZXingOptions& options = ZXingOptions());

/// The same behind CodeDecoder (request.max_codes is used; see above for what is not).
class ZXingCodeDecoder : public CodeDecoder {
 public:
  explicit ZXingCodeDecoder(const ZXingOptions& options = ZXingOptions()) : options_(options) {}
  const char* name() const override { return "zxing-cpp"; }
  std::vector<RawCode> decode(const cv::Mat& image_mono8, const DecodeRequest& request, bool* timed_out) override;

 private:
  ZXingOptions options_;
};

}  // namespace ground_node_localization
