#include "ground_node_localization/node_model.h"

#include <cmath>
#include <cstdio>
#include <sstream>
#include <stdexcept>

namespace ground_node_localization {

long long NodeModel::maxId() const {
  long long max_id = 1;
  for (int i = 0; i < id_digits; ++i) max_id *= 10;
  return max_id - 1;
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
  else if (code_modules < 10 || code_modules > 26 || code_modules % 2 != 0)
    why << "code_modules must be an ECC 200 square size from 10 to 26 (even), not " << code_modules;
  else if (id_digits < 1 || id_digits > 9)
    why << "id_digits must be 1..9, not " << id_digits;
  return why.str();
}

}  // namespace ground_node_localization
