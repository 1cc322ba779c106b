// ExposureEstimator: the exposure the smeared-sticker fits measure.
#include <cmath>
#include <limits>

#include <gtest/gtest.h>

#include "ground_node_localization/exposure_estimator.h"

using ground_node_localization::ExposureEstimator;

TEST(ExposureEstimator, NothingMeasuredIsZero) {
  const ExposureEstimator estimator;
  EXPECT_EQ(estimator.exposureS(), 0.0);
  EXPECT_EQ(estimator.measurements(), 0u);
}

TEST(ExposureEstimator, OneFitGivesTheAssumedExposureTimesItsFactor) {
  ExposureEstimator estimator;
  estimator.observe(0.004, 2.5);
  EXPECT_NEAR(estimator.exposureS(), 0.010, 1e-12);
}

// A few odd fits among many do not move the median; the window forgets the old exposure.
TEST(ExposureEstimator, MedianOfTheLastWindowFollowsAChange) {
  ExposureEstimator estimator(9);
  for (int i = 0; i < 9; ++i) estimator.observe(0.004, i % 4 == 3 ? 0.5 : 2.5);  // 2 of 9 odd
  EXPECT_NEAR(estimator.exposureS(), 0.010, 1e-12);
  for (int i = 0; i < 5; ++i) estimator.observe(0.010, 0.6);  // the light came up: 6 ms
  EXPECT_NEAR(estimator.exposureS(), 0.006, 1e-12);
  EXPECT_EQ(estimator.measurements(), 14u);
  estimator.reset();
  EXPECT_EQ(estimator.exposureS(), 0.0);
}

TEST(ExposureEstimator, BrokenMeasurementsAreIgnoredAndTheRangeKept) {
  ExposureEstimator estimator;
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  for (double assumed : {nan, inf, -0.004, 0.0})
    for (double factor : {nan, inf, -1.0, 0.0, 1.0}) estimator.observe(assumed, factor);
  for (double factor : {nan, inf, -1.0, 0.0}) estimator.observe(0.004, factor);
  EXPECT_EQ(estimator.measurements(), 0u);
  estimator.observe(0.09, 2.5);  // 225 ms: beyond exposure_s's range
  EXPECT_DOUBLE_EQ(estimator.exposureS(), ExposureEstimator::kMaxExposureS);
  estimator.reset();
  estimator.observe(1e-6, 0.5);
  EXPECT_DOUBLE_EQ(estimator.exposureS(), ExposureEstimator::kMinExposureS);
}
