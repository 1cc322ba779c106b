// Benchmark (not a test): load time of a 100,000-node map and the median nearest-node query.
// Usage: benchmark_node_map [--nodes N] [--repeat R]
#include <algorithm>
#include <cmath>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <string>
#include <unistd.h>
#include <vector>

#include "ground_node_localization/node_map.h"
#include "tool_options.h"

using namespace ground_node_localization;
using Clock = std::chrono::steady_clock;

static double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

int main(int argc, char** argv) {
  namespace po = tool_options::po;
  long long nodes_option = 100000, repeat_option = 5;
  po::options_description options("options", 120);
  options.add_options()
      ("nodes",
       tool_options::rangedInteger(&nodes_option, 1, 10000000, "nodes")->value_name("N")->default_value(100000),
       "nodes of the generated map")
      ("repeat", tool_options::rangedInteger(&repeat_option, 1, 1000, "repeat")->value_name("R")->default_value(5),
       "loads timed");
  tool_options::parseOrExit("benchmark_node_map", argc, argv, options,
                            "usage: benchmark_node_map [--nodes N] [--repeat R]\n\n"
                            "Load time of a generated node map and the median nearest-node query.\n");
  const int node_count = static_cast<int>(nodes_option);
  const int repeat = static_cast<int>(repeat_option);

  // A warehouse-like grid: 1.2 m spacing with placement error, shuffled non-sequential ids.
  std::mt19937 rng(42);
  std::normal_distribution<double> jitter(0.0, 0.01);
  const int columns = static_cast<int>(std::ceil(std::sqrt(node_count * 1.5)));
  std::vector<long long> ids(node_count);
  for (int i = 0; i < node_count; ++i) ids[i] = i;
  std::shuffle(ids.begin(), ids.end(), rng);
  std::vector<GroundNode> nodes;
  for (int i = 0; i < node_count; ++i)
    nodes.push_back({ids[i], 1.2 * (i % columns) + jitter(rng), 1.2 * (i / columns) + jitter(rng),
                     (rng() % 4) * M_PI / 2});
  const NodeMap generated("map", 0.0, NodeModel(), nodes, "generated");
  char path[] = "/tmp/gnl_benchmark_nodes_XXXXXX";
  const int fd = mkstemp(path);
  if (fd < 0) {
    std::perror("mkstemp");
    return 1;
  }
  close(fd);
  generated.saveFile(path);

  std::vector<double> load_ms;
  double block_ms = 0.0;
  NodeMap map;
  for (int r = 0; r < repeat; ++r) {
    const auto t0 = Clock::now();
    map = NodeMap::loadFile(path);
    load_ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
  }
  // The same map in block style goes through yaml-cpp: the general path, for comparison.
  {
    std::string block = "frame_id: map\nnodes:\n";
    char line[160];
    for (const GroundNode& n : nodes) {
      std::snprintf(line, sizeof(line), "  - id: %lld\n    x: %.4f\n    y: %.4f\n    yaw: %.6f\n", n.id, n.x, n.y, n.yaw);
      block += line;
    }
    const auto t0 = Clock::now();
    const NodeMap slow = NodeMap::loadString(block, "block-style");
    block_ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
    if (slow.size() != map.size()) return 1;
  }
  std::remove(path);

  // Queries timed in batches of 1000 (a single query is too short for the clock).
  const double width = 1.2 * columns, height = 1.2 * (node_count / columns + 1);
  std::uniform_real_distribution<double> qx(-2.0, width + 2.0), qy(-2.0, height + 2.0);
  const int batches = 200, batch = 1000;
  std::vector<double> query_us;
  std::vector<std::pair<double, double>> queries(batch);
  volatile long long sink = 0;
  for (int b = 0; b < batches; ++b) {
    for (auto& q : queries) q = {qx(rng), qy(rng)};
    const auto t0 = Clock::now();
    for (const auto& q : queries) sink = sink + map.nearest(q.first, q.second)->id;
    query_us.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count() / batch);
  }
  std::vector<double> radius_us;
  for (int b = 0; b < 50; ++b) {
    for (auto& q : queries) q = {qx(rng), qy(rng)};
    const auto t0 = Clock::now();
    for (int i = 0; i < 100; ++i) sink = sink + map.withinRadius(queries[i].first, queries[i].second, 5.0).size();
    radius_us.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count() / 100);
  }

  std::printf("node map benchmark: %d nodes, %d loads, %d x %d nearest queries\n", node_count, repeat, batches, batch);
  std::printf("  load (parse, validate, index): median %.0f ms, min %.0f ms   (goal < 1000 ms)\n", median(load_ms),
              *std::min_element(load_ms.begin(), load_ms.end()));
  std::printf("  load of the same map in block style (general YAML path): %.0f ms\n", block_ms);
  std::printf("  nearest-node query: median %.3f us                  (goal < 5 us)\n", median(query_us));
  std::printf("  nodes within 5 m: median %.3f us\n", median(radius_us));
  return 0;
}
