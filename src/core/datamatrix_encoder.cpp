#include "ground_node_localization/datamatrix_encoder.h"

#include <dmtx.h>

#include <stdexcept>

namespace ground_node_localization {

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

}  // namespace ground_node_localization
