// propagateCovariance against a Monte Carlo of the same composition.
#include <gtest/gtest.h>

#include <opencv2/calib3d.hpp>
#include <random>

#include "ground_node_localization/pose_covariance.h"

using namespace ground_node_localization;

namespace {
Pose makePose(double rx, double ry, double rz, double x, double y, double z) {
  return Pose::fromRvecTvec({rx, ry, rz}, {x, y, z});
}
cv::Vec3d rotationLog(const cv::Matx33d& r) {
  cv::Vec3d v;
  cv::Rodrigues(r, v);
  return v;
}
}  // namespace

TEST(PoseCovariance, MatchesMonteCarlo) {
  const Pose a = makePose(0.1, -0.2, 1.2, 3.0, -1.0, 0.0);     // node in map
  const Pose p = makePose(2.2, 0.3, -0.4, 0.1, 0.4, 1.1);      // camera in node
  const Pose b = makePose(-0.5, 0.2, 0.9, 0.05, -0.3, -0.2);   // base in camera
  // A correlated covariance for p.
  cv::Matx66d l = cv::Matx66d::zeros();
  const double sig[6] = {0.004, 0.006, 0.01, 0.003, 0.002, 0.005};
  for (int i = 0; i < 6; ++i) l(i, i) = sig[i];
  l(2, 4) = 0.004;
  l(0, 5) = -0.002;
  const cv::Matx66d cov = l * l.t();
  const cv::Matx66d predicted = propagateCovariance(a, p, cov, b);

  const Pose nominal = a * p * b;
  std::mt19937 rng(3);
  std::normal_distribution<double> n01;
  const int samples = 40000;
  cv::Matx66d sampled = cv::Matx66d::zeros();
  for (int s = 0; s < samples; ++s) {
    cv::Vec6d z;
    for (int i = 0; i < 6; ++i) z[i] = n01(rng);
    const cv::Vec6d d = l * z;
    Pose q = p;
    q.translation += cv::Vec3d(d[0], d[1], d[2]);
    cv::Matx33d dr;
    cv::Rodrigues(cv::Vec3d(d[3], d[4], d[5]), dr);
    q.rotation = dr * p.rotation;
    const Pose x = a * q * b;
    const cv::Vec3d dt = x.translation - nominal.translation;
    const cv::Vec3d dth = rotationLog(x.rotation * nominal.rotation.t());
    const cv::Vec6d e(dt[0], dt[1], dt[2], dth[0], dth[1], dth[2]);
    sampled += e * e.t();
  }
  sampled *= 1.0 / samples;
  for (int r = 0; r < 6; ++r)
    for (int c = 0; c < 6; ++c) {
      const double scale = std::sqrt(predicted(r, r) * predicted(c, c));
      EXPECT_NEAR(sampled(r, c), predicted(r, c), 0.03 * scale + 1e-12) << r << "," << c;
    }
}

TEST(PoseCovariance, YawOfRotationZ) {
  EXPECT_NEAR(yawOf(Pose::rotationZ(2.5).rotation), 2.5, 1e-12);
  EXPECT_NEAR(yawOf(Pose::rotationZ(-1.0).rotation), -1.0, 1e-12);
}
