// simulate --workers: the fleet's walks in one warehouse (planFleet).
#include <gtest/gtest.h>

#include <cmath>
#include <set>
#include <stdexcept>

#include "ground_node_localization/sim/fleet.h"

namespace sim = ground_node_localization::sim;

namespace {

sim::Warehouse warehouse() { return sim::Warehouse(sim::WarehouseOptions(), ground_node_localization::NodeModel(), 12); }

}  // namespace

TEST(SimFleet, NamesSeedsPhasesAndDistinctStarts) {
  const sim::Warehouse w = warehouse();
  sim::WalkOptions walk;
  walk.duration_s = 10;
  sim::FleetOptions options;
  options.workers = 8;
  const std::vector<sim::FleetWorker> fleet = sim::planFleet(w, sim::scenarioByName("slow"), walk, 12, 5.0, options);
  ASSERT_EQ(fleet.size(), 8u);
  std::set<std::uint64_t> seeds;
  for (std::size_t k = 0; k < fleet.size(); ++k) {
    EXPECT_EQ(fleet[k].name, sim::fleetWorkerName(static_cast<int>(k)));
    EXPECT_NEAR(fleet[k].frame_phase_s, k / (8 * 5.0), 1e-12);  // interleaved within one frame period
    seeds.insert(fleet[k].seed);
    for (std::size_t j = 0; j < k; ++j) {
      const cv::Vec3d a = fleet[k].walk.vestInMap(0).t, b = fleet[j].walk.vestInMap(0).t;
      EXPECT_GE(std::hypot(a[0] - b[0], a[1] - b[1]), options.min_start_separation_m) << k << " vs " << j;
    }
  }
  EXPECT_EQ(seeds.size(), 8u);
  EXPECT_EQ(sim::fleetWorkerName(0), "worker_01");
  EXPECT_EQ(sim::fleetWorkerName(11), "worker_12");
}

TEST(SimFleet, SameSeedSameFleetAndTheWalksDiffer) {
  const sim::Warehouse w = warehouse();
  sim::WalkOptions walk;
  walk.duration_s = 10;
  sim::FleetOptions options;
  options.workers = 3;
  const auto a = sim::planFleet(w, sim::scenarioByName("slow"), walk, 12, 5.0, options);
  const auto b = sim::planFleet(w, sim::scenarioByName("slow"), walk, 12, 5.0, options);
  for (std::size_t k = 0; k < a.size(); ++k) {
    EXPECT_EQ(a[k].seed, b[k].seed);
    for (double t = 0; t <= 10; t += 0.5) {
      const cv::Vec3d pa = a[k].walk.vestInMap(t).t, pb = b[k].walk.vestInMap(t).t;
      EXPECT_EQ(pa[0], pb[0]);
      EXPECT_EQ(pa[1], pb[1]);
    }
  }
  // Nobody walks in anyone's footsteps: at every half second the workers are apart.
  for (double t = 0; t <= 10; t += 0.5)
    for (std::size_t k = 1; k < a.size(); ++k) {
      const cv::Vec3d p = a[k].walk.vestInMap(t).t, q = a[0].walk.vestInMap(t).t;
      EXPECT_GT(std::hypot(p[0] - q[0], p[1] - q[1]), 0.3) << "t = " << t;
    }
}

TEST(SimFleet, RefusesImpossibleFleets) {
  const sim::Warehouse w = warehouse();
  sim::WalkOptions walk;
  walk.duration_s = 5;
  sim::FleetOptions options;
  options.workers = 0;
  EXPECT_THROW(sim::planFleet(w, sim::scenarioByName("slow"), walk, 1, 5.0, options), std::invalid_argument);
  options.workers = 100;
  EXPECT_THROW(sim::planFleet(w, sim::scenarioByName("slow"), walk, 1, 5.0, options), std::invalid_argument);
  options.workers = 5;
  options.min_start_separation_m = 1000.0;  // larger than the warehouse
  EXPECT_THROW(sim::planFleet(w, sim::scenarioByName("slow"), walk, 1, 5.0, options), std::runtime_error);
}
