#include "ground_node_localization/exposure_estimator.h"

#include <algorithm>
#include <cmath>

namespace ground_node_localization {

constexpr std::size_t ExposureEstimator::kDefaultWindow;
constexpr double ExposureEstimator::kMinExposureS;
constexpr double ExposureEstimator::kMaxExposureS;

ExposureEstimator::ExposureEstimator(std::size_t window) : window_(std::max<std::size_t>(1, window)) {}

void ExposureEstimator::observe(double assumed_exposure_s, double smear_factor) {
  if (!std::isfinite(assumed_exposure_s) || !std::isfinite(smear_factor) || !(assumed_exposure_s > 0) ||
      !(smear_factor > 0))
    return;
  const double measured = std::min(std::max(assumed_exposure_s * smear_factor, kMinExposureS), kMaxExposureS);
  if (recent_s_.size() < window_) {
    recent_s_.push_back(measured);
  } else {
    recent_s_[next_] = measured;
    next_ = (next_ + 1) % recent_s_.size();
  }
  ++count_;
}

double ExposureEstimator::exposureS() const {
  if (recent_s_.empty()) return 0.0;
  std::vector<double> sorted = recent_s_;
  std::sort(sorted.begin(), sorted.end());
  const std::size_t n = sorted.size();
  return n % 2 ? sorted[n / 2] : 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]);
}

void ExposureEstimator::reset() {
  recent_s_.clear();
  next_ = 0;
  count_ = 0;
}

}  // namespace ground_node_localization
