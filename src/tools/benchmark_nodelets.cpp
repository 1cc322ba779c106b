// Benchmark (not a test): the pipeline's nodelets in one manager against the same stages as
// separate nodes, in one run, on frames of a bag.
//
//   benchmark_nodelets --bag FILE.bag --node-map NODES.yaml [--frames N] [--one-core]
//
// "manager": this process is the manager (nodelet::Loader) and also plays the camera, publishing
// each image as a ConstPtr: the stages pass pointers. "separate": each stage runs as its own
// process (nodelet standalone) and this process is a separate camera node: every hop between
// stages serializes the image, as the paper's prototype did. Latency is measured from the
// camera's publish to the arrival of the frame's NodeDetection; transport is that latency minus
// the time the stages report having worked on the frame. Needs a running roscore.
#include "tool_options.h"

#include <nodelet/loader.h>
#include <ros/ros.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <sched.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <tf2_msgs/TFMessage.h>
#include <unistd.h>

#include <algorithm>
#include <condition_variable>
#include <cstdio>
#include <map>
#include <mutex>
#include <numeric>
#include <string>
#include <vector>

#include "ground_node_localization/NodeDetection.h"
#include "tool_stats.h"

namespace {

struct Frame {
  sensor_msgs::ImagePtr image;
  sensor_msgs::CameraInfoPtr info;
};

using ground_node_localization::tool_stats::percentile;

double cpuSeconds() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  return usage.ru_utime.tv_sec + usage.ru_utime.tv_usec * 1e-6 + usage.ru_stime.tv_sec + usage.ru_stime.tv_usec * 1e-6;
}

double childCpuSeconds(pid_t pid) {
  char path[64];
  std::snprintf(path, sizeof(path), "/proc/%d/stat", pid);
  FILE* f = std::fopen(path, "r");
  if (!f) return 0.0;
  unsigned long utime = 0, stime = 0;
  // Fields 14 and 15 (utime, stime) in clock ticks; the command name is in parentheses.
  char buffer[1024];
  const std::size_t n = std::fread(buffer, 1, sizeof(buffer) - 1, f);
  std::fclose(f);
  buffer[n] = 0;
  const char* p = std::strrchr(buffer, ')');
  if (!p) return 0.0;
  std::sscanf(p + 2, "%*c %*d %*d %*d %*d %*d %*u %*u %*u %*u %*u %lu %lu", &utime, &stime);
  return static_cast<double>(utime + stime) / sysconf(_SC_CLK_TCK);
}

// Receives NodeDetections and matches them to publish times.
class Probe {
 public:
  explicit Probe(ros::NodeHandle& nh) {
    sub_ = nh.subscribe("ground_node/detections", 1000, &Probe::onDetection, this);
  }
  void expect(const ros::Time& stamp, const ros::WallTime& sent) {
    std::lock_guard<std::mutex> lock(mutex_);
    sent_[stamp.toNSec()] = sent;
  }
  void onDetection(const ground_node_localization::NodeDetectionConstPtr& d) {
    const ros::WallTime now = ros::WallTime::now();
    std::lock_guard<std::mutex> lock(mutex_);
    const auto it = sent_.find(d->header.stamp.toNSec());
    if (it == sent_.end()) return;
    const double latency_ms = (now - it->second).toSec() * 1e3;
    // Work reported by the stages (the pose stage's total includes its own steps).
    double work_ms = 0.0;
    for (std::size_t i = 0; i < d->stage_names.size() && i < d->stage_ms.size(); ++i)
      if (d->stage_names[i] != "grid" && d->stage_names[i] != "orientation" && d->stage_names[i] != "pnp")
        work_ms += d->stage_ms[i];
    latency_ms_.push_back(latency_ms);
    transport_ms_.push_back(std::max(0.0, latency_ms - work_ms));
    work_ms_.push_back(work_ms);
    cv_.notify_all();
  }
  bool waitFor(std::size_t count, double timeout_s) {
    std::unique_lock<std::mutex> lock(mutex_);
    return cv_.wait_for(lock, std::chrono::duration<double>(timeout_s), [&] { return latency_ms_.size() >= count; });
  }
  void reset() {
    std::lock_guard<std::mutex> lock(mutex_);
    sent_.clear(), latency_ms_.clear(), transport_ms_.clear(), work_ms_.clear();
  }
  std::mutex mutex_;
  std::condition_variable cv_;
  std::map<uint64_t, ros::WallTime> sent_;
  std::vector<double> latency_ms_, transport_ms_, work_ms_;
  ros::Subscriber sub_;
};

struct RunResult {
  std::size_t sent = 0, received = 0;
  double latency_median_ms = 0, latency_p99_ms = 0, transport_median_ms = 0, work_median_ms = 0, cpu_percent = 0;
};

// Publishes `frames` at `rate_hz` (stamps advance by the real period so that every frame is new).
RunResult play(ros::Publisher& image_pub, ros::Publisher& info_pub, Probe& probe, std::vector<Frame>& frames,
               double rate_hz, std::size_t count, const std::vector<pid_t>& children, uint64_t* stamp_ns) {
  probe.reset();
  const double cpu0 = cpuSeconds();
  double child0 = 0;
  for (pid_t p : children) child0 += childCpuSeconds(p);
  const ros::WallTime start = ros::WallTime::now();
  ros::WallRate rate(rate_hz);
  for (std::size_t i = 0; i < count; ++i) {
    Frame& f = frames[i % frames.size()];
    *stamp_ns += static_cast<uint64_t>(1e9 / rate_hz);
    // A fresh message per frame: a subscriber may still hold the previous one.
    sensor_msgs::ImagePtr image(new sensor_msgs::Image(*f.image));
    sensor_msgs::CameraInfoPtr info(new sensor_msgs::CameraInfo(*f.info));
    image->header.stamp.fromNSec(*stamp_ns);
    info->header.stamp = image->header.stamp;
    info_pub.publish(info);
    probe.expect(image->header.stamp, ros::WallTime::now());
    image_pub.publish(image);
    rate.sleep();
  }
  probe.waitFor(count, 5.0);
  const double wall = (ros::WallTime::now() - start).toSec();
  double child1 = 0;
  for (pid_t p : children) child1 += childCpuSeconds(p);
  RunResult r;
  std::lock_guard<std::mutex> lock(probe.mutex_);
  r.sent = count;
  r.received = probe.latency_ms_.size();
  r.latency_median_ms = percentile(probe.latency_ms_, 0.5);
  r.latency_p99_ms = percentile(probe.latency_ms_, 0.99);
  r.transport_median_ms = percentile(probe.transport_ms_, 0.5);
  r.work_median_ms = percentile(probe.work_ms_, 0.5);
  r.cpu_percent = 100.0 * ((cpuSeconds() - cpu0) + (child1 - child0)) / wall;
  return r;
}

void print(const char* label, double rate_hz, const RunResult& r) {
  std::printf("  %-9s %5.1f Hz: %zu/%zu frames, latency median %6.2f ms p99 %6.2f ms, stages' work %6.2f ms, "
              "transport %5.2f ms, CPU %5.1f %%\n",
              label, rate_hz, r.received, r.sent, r.latency_median_ms, r.latency_p99_ms, r.work_median_ms,
              r.transport_median_ms, r.cpu_percent);
}

pid_t spawn(const std::vector<std::string>& args) {
  const pid_t pid = fork();
  if (pid == 0) {
    std::vector<char*> argv;
    for (const std::string& a : args) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    execvp(argv[0], argv.data());
    _exit(127);
  }
  return pid;
}

}  // namespace

int main(int argc, char** argv) {
  namespace po = ground_node_localization::tool_options::po;
  std::string bag_path, node_map;
  long long frames_option = 90;
  bool one_core = false;
  po::options_description options("options", 120);
  options.add_options()
      ("bag", po::value(&bag_path)->value_name("FILE"), "a bag of the interface.md layout (required)")
      ("node-map", po::value(&node_map)->value_name("FILE"), "its node map (required)")
      ("frames", ground_node_localization::tool_options::rangedInteger(&frames_option, 10, 1000000, "frames")
                     ->value_name("N")->default_value(90),
       "frames per run")
      ("one-core", po::bool_switch(&one_core), "pin everything to one core");
  ground_node_localization::tool_options::parseOrExit(
      "benchmark_nodelets", argc, argv, options,
      "usage: benchmark_nodelets --bag FILE.bag --node-map NODES.yaml [--frames N] [--one-core]\n\n"
      "The pipeline's nodelets in one manager against the same stages as separate nodes, on frames of a bag.\n"
      "Needs a running roscore.\n",
      "", true);
  if (bag_path.empty() || node_map.empty())
    ground_node_localization::tool_options::refuse("benchmark_nodelets", "--bag and --node-map are required");
  const int frames_per_run = static_cast<int>(frames_option);
  if (one_core) {
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(0, &set);
    sched_setaffinity(0, sizeof(set), &set);  // children inherit it
  }

  std::vector<Frame> frames;
  tf2_msgs::TFMessage mount;
  try {
    rosbag::Bag bag(bag_path, rosbag::bagmode::Read);
    sensor_msgs::CameraInfoPtr info;
    for (const rosbag::MessageInstance& m : rosbag::View(bag)) {
      if (m.getTopic() == "/camera/camera_info") info = m.instantiate<sensor_msgs::CameraInfo>();
      else if (m.getTopic() == "/tf_static") mount = *m.instantiate<tf2_msgs::TFMessage>();
      else if (m.getTopic() == "/camera/image_raw" && info && frames.size() < 150)
        frames.push_back({m.instantiate<sensor_msgs::Image>(), info});
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "benchmark_nodelets: cannot read %s: %s\n", bag_path.c_str(), e.what());
    return 1;
  }
  if (frames.empty()) {
    std::fprintf(stderr, "benchmark_nodelets: no /camera/image_raw with camera_info in %s\n", bag_path.c_str());
    return 1;
  }

  ros::init(argc, argv, "benchmark_nodelets", ros::init_options::NoSigintHandler);
  if (!ros::master::check()) {
    std::fprintf(stderr, "benchmark_nodelets: no roscore (start one, or use scripts/benchmark_nodelets)\n");
    return 1;
  }
  ros::NodeHandle nh;
  ros::param::set("/use_sim_time", false);
  for (const char* stage : {"node_detector", "code_reader", "pose_estimator"}) {
    ros::param::set(std::string("/") + stage + "/node_map", node_map);
  }
  ros::param::set("/pose_estimator/tf_mode", std::string("none"));
  ros::AsyncSpinner spinner(4);
  spinner.start();
  ros::Publisher image_pub = nh.advertise<sensor_msgs::Image>("camera/image_raw", 5);
  ros::Publisher info_pub = nh.advertise<sensor_msgs::CameraInfo>("camera/camera_info", 5);
  ros::Publisher tf_pub = nh.advertise<tf2_msgs::TFMessage>("/tf_static", 1, true);
  tf_pub.publish(mount);
  Probe probe(nh);
  uint64_t stamp_ns = 1000000000ull;
  std::printf("benchmark_nodelets: %zu frames of %ux%u from %s, %d frames per run%s\n", frames.size(),
              frames[0].image->width, frames[0].image->height, bag_path.c_str(), frames_per_run,
              one_core ? ", pinned to one core" : "");

  auto waitConnected = [&](double timeout_s) {
    const ros::WallTime deadline = ros::WallTime::now() + ros::WallDuration(timeout_s);
    while (ros::WallTime::now() < deadline &&
           (image_pub.getNumSubscribers() == 0 || probe.sub_.getNumPublishers() == 0))
      ros::WallDuration(0.05).sleep();
    ros::WallDuration(1.0).sleep();  // let the downstream stages connect too
  };

  std::vector<std::pair<double, RunResult>> manager_runs, separate_runs;
  {
    nodelet::Loader manager(false);
    const nodelet::M_string remap;
    const nodelet::V_string args;
    for (const auto& stage : std::vector<std::pair<std::string, std::string>>{
             {"/node_detector", "ground_node_localization/NodeDetector"},
             {"/code_reader", "ground_node_localization/CodeReader"},
             {"/pose_estimator", "ground_node_localization/PoseEstimator"}})
      if (!manager.load(stage.first, stage.second, remap, args)) {
        std::fprintf(stderr, "benchmark_nodelets: cannot load %s (is the package's devel space sourced?)\n",
                     stage.second.c_str());
        return 1;
      }
    waitConnected(20.0);
    play(image_pub, info_pub, probe, frames, 5.0, 10, {}, &stamp_ns);  // warm-up: reference features
    for (double hz : {5.0, 15.0, 30.0, 45.0, 60.0})
      manager_runs.emplace_back(hz, play(image_pub, info_pub, probe, frames, hz, frames_per_run, {}, &stamp_ns));
    manager.clear();
  }
  {
    std::vector<pid_t> children;
    for (const auto& stage : std::vector<std::pair<std::string, std::string>>{
             {"node_detector", "ground_node_localization/NodeDetector"},
             {"code_reader", "ground_node_localization/CodeReader"},
             {"pose_estimator", "ground_node_localization/PoseEstimator"}})
      children.push_back(spawn({"rosrun", "nodelet", "nodelet", "standalone", stage.second, "__name:=" + stage.first}));
    waitConnected(30.0);
    play(image_pub, info_pub, probe, frames, 5.0, 10, children, &stamp_ns);
    for (double hz : {5.0, 15.0, 30.0})
      separate_runs.emplace_back(hz, play(image_pub, info_pub, probe, frames, hz, frames_per_run, children, &stamp_ns));
    for (pid_t p : children) kill(p, SIGINT);
    for (pid_t p : children) waitpid(p, nullptr, 0);
  }

  std::printf("one manager (pointers between stages):\n");
  for (const auto& r : manager_runs) print("manager", r.first, r.second);
  std::printf("separate nodes (the image serialized at every hop):\n");
  for (const auto& r : separate_runs) print("separate", r.first, r.second);
  double sustained = 0;
  for (const auto& r : manager_runs)
    if (r.second.received >= 0.98 * r.second.sent) sustained = r.first;
  const RunResult& m15 = manager_runs[1].second;
  const RunResult& s15 = separate_runs[1].second;
  std::printf("summary: at 15 Hz, latency %.2f ms in one manager vs %.2f ms as separate nodes (%.1fx); "
              "transport %.2f vs %.2f ms per frame; CPU at 5 Hz %.1f %% (manager); highest rate with >= 98 %% "
              "of frames processed: %.0f Hz\n",
              m15.latency_median_ms, s15.latency_median_ms,
              m15.latency_median_ms > 0 ? s15.latency_median_ms / m15.latency_median_ms : 0.0, m15.transport_median_ms,
              s15.transport_median_ms, manager_runs[0].second.cpu_percent, sustained);
  spinner.stop();
  ros::shutdown();
  return 0;
}
