// Several workers walking one warehouse at the same time (simulate --workers N; ROS-free). Each
// worker has its own walk, seed, device calibration and mount, its namespace and frame prefix
// (worker_01, worker_02, ...), and a camera whose frames start at its own phase of the frame
// period: worn devices are not synchronized, and interleaved frames load a shared graph evenly.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "ground_node_localization/sim/walker.h"

namespace ground_node_localization {
namespace sim {

/// "worker_01" for index 0: the namespace and frame prefix of a simulated worker.
std::string fleetWorkerName(int index);
/// Everything random of worker `index` derives from this (worker 0 included: no worker's walk is the
/// single-worker walk of `seed`, so a fleet bag is never mistaken for one).
std::uint64_t fleetWorkerSeed(std::uint64_t seed, int index);

struct FleetWorker {
  std::string name;             ///< namespace and frame prefix
  std::uint64_t seed = 0;       ///< fleetWorkerSeed, possibly re-drawn for a distinct start
  Walk walk;
  double frame_phase_s = 0;     ///< the camera's first exposure starts this long after time 0
};

struct FleetOptions {
  int workers = 2;
  /// Start nodes at least this far apart: two wearers never start over the same node, so a fix
  /// taken from another worker's camera is told apart from one's own truth.
  double min_start_separation_m = 3.0;
  int max_seed_attempts = 64;   ///< re-draws per worker before giving up
};

/// Plans `options.workers` walks of `scenario` in `warehouse`, deterministic from `seed`; worker k's
/// frames start at k / (workers * rate_hz). Throws std::invalid_argument on a worker count outside
/// 1..99, std::runtime_error when the warehouse has no room for that many distinct starts.
std::vector<FleetWorker> planFleet(const Warehouse& warehouse, const Scenario& scenario,
                                   const WalkOptions& walk_options, std::uint64_t seed, double rate_hz,
                                   const FleetOptions& options);

}  // namespace sim
}  // namespace ground_node_localization
