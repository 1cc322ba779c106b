// The ground node layout (shared/spec/ground-node.md): sticker, 3 x 3 cells, DataMatrix codes.
#pragma once

#include <array>
#include <string>

namespace ground_node_localization {

/// Geometry of one ground node sticker. All lengths in metres. Defaults are the spec's.
struct NodeModel {
  double sticker_size = 0.100;  ///< side of the white sticker
  double cell_pitch = 0.030;    ///< centre-to-centre distance of neighbouring cells
  double cell_size = 0.015;     ///< side of a code and of the solid orientation square
  int code_modules = 10;        ///< DataMatrix modules per side (ECC 200 square symbol)
  int id_digits = 5;            ///< digits of the node id in a payload; the cell digit follows

  /// Largest node id the payload can carry (10^id_digits - 1).
  long long maxId() const;
  /// Side of one DataMatrix module, metres.
  double moduleSize() const { return cell_size / code_modules; }
  /// Centre of cell k (0..8) in the node frame (x right, y up, metres): row r = k / 3,
  /// column c = k % 3, centre ((c - 1) * pitch, (1 - r) * pitch).
  std::array<double, 2> cellCentre(int cell) const;
  /// Payload of cell `cell` (1..8) of node `id`: id zero-padded to id_digits, then the cell digit.
  std::string payload(long long id, int cell) const;

  /// Digits an ECC 200 square symbol of `code_modules` modules carries (ISO/IEC 16022: two digits per
  /// data codeword), or 0 when `code_modules` is not a square size this package supports (10..26, even).
  static int digitCapacity(int code_modules);

  /// Empty when the model is self-consistent, else the reason (e.g. cells overlap the edge, the
  /// payload does not fit the symbol size).
  std::string validationError() const;
};

}  // namespace ground_node_localization
