// Summary statistics shared by the benchmark tools.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <vector>

namespace ground_node_localization {
namespace tool_stats {

/// The nearest-rank percentile of `values` for the fraction `q` in [0, 1] (0.5: the median, 0.99: p99);
/// NaN when there are none.
inline double percentile(std::vector<double> values, double q) {
  if (values.empty()) return NAN;
  std::sort(values.begin(), values.end());
  const double rank = std::ceil(q * static_cast<double>(values.size()));
  const std::size_t i = rank < 1.0 ? 0 : static_cast<std::size_t>(rank) - 1;
  return values[std::min(values.size() - 1, i)];
}

}  // namespace tool_stats
}  // namespace ground_node_localization
