#include "ground_node_localization/sim/datamatrix.h"

#include <dmtx.h>

#include <stdexcept>

namespace ground_node_localization {
namespace sim {

std::vector<std::string> decodeDataMatrix(const cv::Mat& gray8, int timeout_ms, int max_codes) {
  std::vector<std::string> payloads;
  if (gray8.empty() || gray8.type() != CV_8UC1) return payloads;
  cv::Mat contiguous = gray8.isContinuous() ? gray8 : gray8.clone();
  DmtxImage* image = dmtxImageCreate(contiguous.data, contiguous.cols, contiguous.rows, DmtxPack8bppK);
  if (image == nullptr) return payloads;
  dmtxImageSetProp(image, DmtxPropImageFlip, DmtxFlipNone);  // our rows run top to bottom
  DmtxDecode* decoder = dmtxDecodeCreate(image, 1);
  if (decoder != nullptr) {
    dmtxDecodeSetProp(decoder, DmtxPropSymbolSize, DmtxSymbolSquareAuto);
    const DmtxTime deadline = dmtxTimeAdd(dmtxTimeNow(), timeout_ms);
    while (static_cast<int>(payloads.size()) < max_codes) {
      DmtxRegion* region = dmtxRegionFindNext(decoder, const_cast<DmtxTime*>(&deadline));
      if (region == nullptr) break;
      DmtxMessage* message = dmtxDecodeMatrixRegion(decoder, region, DmtxUndefined);
      if (message != nullptr) {
        payloads.emplace_back(reinterpret_cast<const char*>(message->output), message->outputIdx);
        dmtxMessageDestroy(&message);
      }
      dmtxRegionDestroy(&region);
    }
    dmtxDecodeDestroy(&decoder);
  }
  dmtxImageDestroy(&image);
  return payloads;
}

}  // namespace sim
}  // namespace ground_node_localization
