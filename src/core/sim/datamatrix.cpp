#include "ground_node_localization/sim/datamatrix.h"

#include <dmtx.h>

#include <stdexcept>

namespace ground_node_localization {
namespace sim {

std::vector<std::uint8_t> encodeDataMatrix(const std::string& payload, int modules) {
  if (modules < 10 || modules > 26 || modules % 2 != 0)
    throw std::runtime_error("DataMatrix: square ECC 200 sizes are 10..26 modules, not " + std::to_string(modules));
  DmtxEncode* encoder = dmtxEncodeCreate();
  if (encoder == nullptr) throw std::runtime_error("DataMatrix: dmtxEncodeCreate failed");
  // Square symbol sizes are enumerated from 10x10 (DmtxSymbol10x10 = 0) in steps of 2 modules.
  dmtxEncodeSetProp(encoder, DmtxPropSizeRequest, DmtxSymbol10x10 + (modules - 10) / 2);
  dmtxEncodeSetProp(encoder, DmtxPropScheme, DmtxSchemeAscii);
  dmtxEncodeSetProp(encoder, DmtxPropModuleSize, 1);
  dmtxEncodeSetProp(encoder, DmtxPropMarginSize, 0);
  dmtxEncodeSetProp(encoder, DmtxPropPixelPacking, DmtxPack8bppK);
  dmtxEncodeSetProp(encoder, DmtxPropImageFlip, DmtxFlipNone);
  std::vector<unsigned char> text(payload.begin(), payload.end());
  if (dmtxEncodeDataMatrix(encoder, static_cast<int>(text.size()), text.data()) == DmtxFail ||
      encoder->image == nullptr || encoder->image->width != modules || encoder->image->height != modules) {
    dmtxEncodeDestroy(&encoder);
    throw std::runtime_error("DataMatrix: payload '" + payload + "' does not fit a " + std::to_string(modules) +
                             "x" + std::to_string(modules) + " symbol");
  }
  const DmtxImage* image = encoder->image;
  std::vector<std::uint8_t> dark(modules * modules);
  for (int r = 0; r < modules; ++r)
    for (int c = 0; c < modules; ++c)
      dark[r * modules + c] = image->pxl[r * image->rowSizeBytes + c] < 128 ? 1 : 0;
  dmtxEncodeDestroy(&encoder);
  return dark;
}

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
