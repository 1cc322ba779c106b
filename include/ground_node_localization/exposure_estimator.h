// The camera's exposure as the motion smear measures it, ROS-free.
//
// A tracked frame's expected smear is the odometry's motion times an exposure (TrackerParams::
// exposure_s). A camera whose exposure differs (auto exposure, a default left in place) smears
// stickers more or less than predicted, and a smear predicted 0.4 times too short keeps the
// smeared-sticker fit from running where it is needed. Every such fit measures the ratio of the smear
// seen to the one predicted (NodeGrid::smear_factor); that ratio times the exposure the prediction
// assumed is one measurement of the exposure. The estimate is the median of the last few, so that one
// odd fit does not move it and a changed exposure (the light changed) is followed within a few fits.
#pragma once

#include <cstddef>
#include <vector>

namespace ground_node_localization {

class ExposureEstimator {
 public:
  /// The median of the last `window` measurements (at least 1).
  explicit ExposureEstimator(std::size_t window = kDefaultWindow);

  /// One smeared-sticker fit: the prediction assumed `assumed_exposure_s` and the fitted smear was
  /// `smear_factor` times the predicted. Ignored unless both are finite and positive; the product is
  /// clamped to [kMinExposureS, kMaxExposureS].
  void observe(double assumed_exposure_s, double smear_factor);

  /// The measured exposure, seconds; 0 until the first measurement.
  double exposureS() const;
  std::size_t measurements() const { return count_; }
  void reset();

  static constexpr std::size_t kDefaultWindow = 9;
  static constexpr double kMinExposureS = 1e-4;
  static constexpr double kMaxExposureS = 0.1;  ///< TrackerParams::exposure_s's range

 private:
  std::size_t window_;
  std::vector<double> recent_s_;  // ring buffer of at most window_
  std::size_t next_ = 0;
  std::size_t count_ = 0;  // all measurements so far
};

}  // namespace ground_node_localization
