// DataMatrix decoding through libdmtx: the simulator checks what a reader can get out of its images
// (ROS-free). It prints its codes with the core's encoder (datamatrix_encoder.h).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "ground_node_localization/datamatrix_encoder.h"

namespace ground_node_localization {
namespace sim {

/// Every payload libdmtx reads in an 8-bit image (row 0 at the top), at most `max_codes`,
/// spending at most about `timeout_ms` milliseconds.
std::vector<std::string> decodeDataMatrix(const cv::Mat& gray8, int timeout_ms, int max_codes = 1);

}  // namespace sim
}  // namespace ground_node_localization
