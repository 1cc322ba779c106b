#include "ground_node_localization/sim/fleet.h"

#include <cmath>
#include <cstdio>
#include <stdexcept>

namespace ground_node_localization {
namespace sim {

std::string fleetWorkerName(int index) {
  char name[32];
  std::snprintf(name, sizeof(name), "worker_%02d", index + 1);
  return name;
}

std::uint64_t fleetWorkerSeed(std::uint64_t seed, int index) {
  return mixSeed(seed, 0xf1ee7, static_cast<std::uint64_t>(index));
}

std::vector<FleetWorker> planFleet(const Warehouse& warehouse, const Scenario& scenario,
                                   const WalkOptions& walk_options, std::uint64_t seed, double rate_hz,
                                   const FleetOptions& options) {
  if (options.workers < 1 || options.workers > 99)
    throw std::invalid_argument("the number of workers must be 1..99, not " + std::to_string(options.workers));
  if (!(rate_hz > 0)) throw std::invalid_argument("the frame rate must be > 0");
  std::vector<FleetWorker> fleet;
  for (int k = 0; k < options.workers; ++k) {
    bool placed = false;
    for (int attempt = 0; attempt < options.max_seed_attempts && !placed; ++attempt) {
      const std::uint64_t worker_seed =
          attempt == 0 ? fleetWorkerSeed(seed, k) : mixSeed(fleetWorkerSeed(seed, k), 0x5eed, attempt);
      Walk walk(warehouse, scenario, walk_options, worker_seed);
      const cv::Vec3d start = walk.vestInMap(0.0).t;
      placed = true;
      for (const FleetWorker& other : fleet) {
        const cv::Vec3d other_start = other.walk.vestInMap(0.0).t;
        placed = placed && std::hypot(start[0] - other_start[0], start[1] - other_start[1]) >=
                               options.min_start_separation_m;
      }
      if (placed) fleet.push_back({fleetWorkerName(k), worker_seed, walk, k / (options.workers * rate_hz)});
    }
    if (!placed)
      throw std::runtime_error("cannot place " + std::to_string(options.workers) + " workers with starts " +
                               std::to_string(options.min_start_separation_m) +
                               " m apart: make the warehouse larger or the fleet smaller");
  }
  return fleet;
}

}  // namespace sim
}  // namespace ground_node_localization
