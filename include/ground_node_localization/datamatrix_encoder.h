// The one DataMatrix (ECC 200) encoder of the package, through libdmtx: the NodeDetector draws its
// reference node with it, and the simulator prints its stickers with it (ROS-free).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace ground_node_localization {

/// Modules of the square ECC 200 symbol of `payload` with `modules` x `modules` modules
/// (10, 12, ... 26), ASCII scheme, row-major, row 0 at the top, 1 = dark. The solid finder "L" is
/// the left column and the bottom row. Throws std::runtime_error when the size is not a square
/// ECC 200 size or the payload does not fit.
std::vector<std::uint8_t> encodeDataMatrix(const std::string& payload, int modules);

}  // namespace ground_node_localization
