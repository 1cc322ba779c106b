#include "ground_node_localization/node_model.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <sstream>
#include <stdexcept>

namespace ground_node_localization {

namespace {

// Bounds of the lengths (metres): a floor sticker, not a floor. The reference node the detector
// renders grows with sticker_size / cell_size (x code_modules x pixels per module), so that ratio
// is bounded too: 20 is three times the spec's 6.7 and keeps the rendering a few megapixels.
constexpr double kMaxLengthM = 1.0;
constexpr double kMaxStickerToCellRatio = 20.0;

}  // namespace

long long NodeModel::maxId() const {
  // Clamped to 18 digits so that an unvalidated model cannot overflow (validationError allows 1..9).
  const int digits = std::max(0, std::min(id_digits, 18));
  long long max_id = 1;
  for (int i = 0; i < digits; ++i) max_id *= 10;
  return max_id - 1;
}

int NodeModel::digitCapacity(int code_modules) {
  // ECC 200 square symbols 10 x 10 .. 26 x 26 hold 3, 5, 8, 12, 18, 22, 30, 36, 44 data codewords
  // (ISO/IEC 16022, table 7); ASCII encodation packs two digits into one codeword. So 10 x 10
  // carries 6 digits: the spec's 5-digit id and its cell digit, and no more. Checked against
  // libdmtx's encoder by test_node_map (PayloadCapacityMatchesTheEncoder).
  static const int kDataCodewords[] = {3, 5, 8, 12, 18, 22, 30, 36, 44};
  if (code_modules < 10 || code_modules > 26 || code_modules % 2 != 0) return 0;
  return 2 * kDataCodewords[(code_modules - 10) / 2];
}

std::array<double, 2> NodeModel::cellCentre(int cell) const {
  if (cell < 0 || cell > 8) throw std::out_of_range("cell index must be 0..8");
  const int row = cell / 3;
  const int col = cell % 3;
  return {(col - 1) * cell_pitch, (1 - row) * cell_pitch};
}

std::string NodeModel::payload(long long id, int cell) const {
  char buffer[32];
  std::snprintf(buffer, sizeof(buffer), "%0*lld%d", id_digits, id, cell);
  return buffer;
}

std::string NodeModel::validationError() const {
  std::ostringstream why;
  if (!(std::isfinite(sticker_size) && sticker_size > 0)) why << "sticker_size must be > 0";
  else if (!(std::isfinite(cell_pitch) && cell_pitch > 0)) why << "cell_pitch must be > 0";
  else if (!(std::isfinite(cell_size) && cell_size > 0)) why << "cell_size must be > 0";
  else if (cell_size >= cell_pitch) why << "cell_size must be smaller than cell_pitch (cells would touch)";
  else if (2 * cell_pitch + cell_size > sticker_size)
    why << "the 3 x 3 cells (2 * cell_pitch + cell_size = " << 2 * cell_pitch + cell_size
        << " m) do not fit on the sticker (" << sticker_size << " m)";
  else if (sticker_size > kMaxLengthM || cell_pitch > kMaxLengthM)
    why << "sticker_size and cell_pitch must be at most " << kMaxLengthM << " m (a sticker, not a floor), not "
        << sticker_size << " and " << cell_pitch;
  else if (sticker_size > kMaxStickerToCellRatio * cell_size)
    why << "sticker_size / cell_size = " << sticker_size / cell_size << " is implausible (at most "
        << kMaxStickerToCellRatio << "; the spec's is 6.7)";
  else if (digitCapacity(code_modules) == 0)
    why << "code_modules must be an ECC 200 square size from 10 to 26 (even), not " << code_modules;
  else if (id_digits < 1 || id_digits > 9)
    why << "id_digits must be 1..9, not " << id_digits;
  else if (id_digits + 1 > digitCapacity(code_modules))
    why << "the payload (id_digits + 1 cell digit = " << id_digits + 1 << " digits) does not fit a " << code_modules
        << " x " << code_modules << " ECC 200 symbol (at most " << digitCapacity(code_modules)
        << " digits): use fewer id_digits or code_modules >= 12";
  return why.str();
}

}  // namespace ground_node_localization
