// DataMatrix symbols through libdmtx: the simulator prints real ECC 200 codes and checks what a
// reader can get out of its images (ROS-free).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

namespace ground_node_localization {
namespace sim {

/// Modules of the square ECC 200 symbol of `payload` with `modules` x `modules` modules
/// (10, 12, ... 26), row-major, row 0 at the top, 1 = dark. The solid finder "L" is the left
/// column and the bottom row. Throws std::runtime_error when the payload does not fit.
std::vector<std::uint8_t> encodeDataMatrix(const std::string& payload, int modules);

/// Every payload libdmtx reads in an 8-bit image (row 0 at the top), at most `max_codes`,
/// spending at most about `timeout_ms` milliseconds.
std::vector<std::string> decodeDataMatrix(const cv::Mat& gray8, int timeout_ms, int max_codes = 1);

}  // namespace sim
}  // namespace ground_node_localization
