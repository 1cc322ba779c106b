// localize_bag: the production nodelets over a bag, as fast as the machine allows, into an output bag.
//
//   localize_bag --node-map NODES.yaml --out OUT.bag [--params YAML] [--tf-mode MODE] [options] IN.bag
//
// Runs NodeDetector, CodeReader and PoseEstimator (nodelet_plugins.xml) in this process with
// nodelet::Loader and plays the bag into them through in-process publishers (the nodelets get the
// ConstPtr; nothing is serialized). Flow control makes the result that of live playback with
// nothing dropped: sim time (/use_sim_time, /clock published from bag time), messages in bag
// order, and for each image k: every non-image message (tf, /vo/odom, ...) with bag time up to
// stamp_k + lookahead is published first (the clock following each one, then set to that point),
// then the image with its camera_info (same stamp), then this waits for the frame's NodeDetection
// before the next image. PoseEstimator finishes a frame once odometry at or after the image stamp
// has arrived or sim time has passed the stamp by its odometry_timeout; the lookahead (default
// odometry_timeout + 0.1 s, at least 0.3 s) covers both.
//
// Images: sensor_msgs/Image, or sensor_msgs/CompressedImage (JPEG/PNG) handed to NodeDetector as they
// are, with its image_transport parameter set to compressed: the nodelet decodes them as it does live
// (ros_conversions.h), so that a recording gives the fixes live playback of it gives.
//
// Never touches a live system: by default it starts `rosmaster --core -p <free port>` of its own and
// stops it on every way out (signals included; the master also dies with this process). --master uses
// the one at ROS_MASTER_URI instead; either way every name it uses lies under a private namespace
// /localize_bag_<pid> (/clock, /use_sim_time, /tf, /tf_static, /diagnostics, /rosout remapped there, the
// nodelets and their parameters in it), and on a shared master that namespace's parameters are deleted
// at the end. Nothing global is written, so nothing needs restoring.
//
// Writes the output topics of interface.md (ground_node/pose, pose_candidates, detections,
// keep_out, the pipeline's /tf, /diagnostics; under their interface names, not the private ones) and
// copies of the input /tf, /tf_static and /ground_truth/pose, so that the output bag alone can be
// evaluated.
#include <arpa/inet.h>
#include <cerrno>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <diagnostic_msgs/DiagnosticArray.h>
#include <geometry_msgs/PolygonStamped.h>
#include <geometry_msgs/PoseArray.h>
#include <geometry_msgs/PoseStamped.h>
#include <geometry_msgs/PoseWithCovarianceStamped.h>
#include <nav_msgs/Odometry.h>
#include <nodelet/loader.h>
#include <ros/package.h>
#include <ros/ros.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <rosgraph_msgs/Clock.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/CompressedImage.h>
#include <sensor_msgs/Image.h>
#include <tf2_msgs/TFMessage.h>
#include <xmlrpcpp/XmlRpcClient.h>
#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <map>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <thread>
#include <tuple>
#include <vector>

#include "../nodelets/ros_conversions.h"
#include "../nodelets/stage_params.h"
#include "ground_node_localization/NodeDetection.h"
#include "ground_node_localization/node_map.h"
#include "tool_options.h"

namespace {

const char* kUsage =
    "usage: localize_bag --node-map NODES.yaml --out OUT.bag [options] IN.bag\n"
    "\n"
    "Runs the package's nodelets (NodeDetector, CodeReader, PoseEstimator) in this process over IN.bag\n"
    "as fast as the machine allows, with the flow control of live playback (nothing dropped), and\n"
    "writes the pipeline's outputs plus the input /tf, /tf_static and /ground_truth/pose to OUT.bag.\n"
    "Images: sensor_msgs/Image or sensor_msgs/CompressedImage (JPEG/PNG, decoded as the live nodelet\n"
    "decodes them). A private rosmaster of its own unless --master; every topic and parameter it uses\n"
    "lies under /localize_bag_<pid>, so a running ROS system is never touched.\n";

const char* kEpilog =
    "\nExit status: 0 done (frames without a NodeDetection are reported in the summary), 1 unreadable\n"
    "input, a write failure or a stage that does not load, 2 bad arguments, 130 interrupted.\n";

std::atomic<bool> g_stop{false};
volatile sig_atomic_t g_signals = 0;
volatile pid_t g_master_pid = -1;  // the private rosmaster, -1 when none runs

// First signal: stop after the current frame, close the bag, stop the master. A second one: the master
// is killed at once and this process ends (kill and _exit are async-signal-safe).
void onSignal(int signal_number) {
  g_stop = true;
  if (++g_signals >= 2) {
    if (g_master_pid > 0) kill(g_master_pid, SIGKILL);
    _exit(128 + signal_number);
  }
}

// Every failure ends as one line and an exit status; thrown, so that main's cleanup (the bag closed, the
// private master stopped, the private parameters deleted) runs on every path.
struct Failure {
  int code;
  std::string reason;
};
[[noreturn]] void fail(int code, const std::string& reason) { throw Failure{code, reason}; }

bool readable(const std::string& path) {
  std::ifstream f(path);
  return f.good();
}

// ---- ROS master --------------------------------------------------------------------------------

bool parseMasterUri(const std::string& uri, std::string* host, int* port) {
  std::string rest = uri;
  const std::string scheme = "http://";
  if (rest.compare(0, scheme.size(), scheme) == 0) rest = rest.substr(scheme.size());
  const std::size_t slash = rest.find('/');
  if (slash != std::string::npos) rest = rest.substr(0, slash);
  const std::size_t colon = rest.rfind(':');
  if (colon == std::string::npos) return false;
  *host = rest.substr(0, colon);
  *port = std::atoi(rest.substr(colon + 1).c_str());
  return !host->empty() && *port > 0 && *port < 65536;
}

// A TCP connection within timeout_s, then the master's getPid over XML-RPC.
bool masterReachable(const std::string& uri, double timeout_s) {
  std::string host;
  int port = 0;
  if (!parseMasterUri(uri, &host, &port)) return false;
  addrinfo hints{}, *res = nullptr;
  hints.ai_family = AF_INET;
  hints.ai_socktype = SOCK_STREAM;
  if (getaddrinfo(host.c_str(), std::to_string(port).c_str(), &hints, &res) != 0 || !res) return false;
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  bool connected = false;
  if (fd >= 0) {
    fcntl(fd, F_SETFL, O_NONBLOCK);
    if (connect(fd, res->ai_addr, res->ai_addrlen) == 0) {
      connected = true;
    } else if (errno == EINPROGRESS) {
      pollfd p{fd, POLLOUT, 0};
      if (poll(&p, 1, static_cast<int>(timeout_s * 1000)) == 1) {
        int err = 0;
        socklen_t len = sizeof(err);
        getsockopt(fd, SOL_SOCKET, SO_ERROR, &err, &len);
        connected = err == 0;
      }
    }
    close(fd);
  }
  freeaddrinfo(res);
  if (!connected) return false;
  XmlRpc::XmlRpcClient client(host.c_str(), port, "/");
  XmlRpc::XmlRpcValue args, result;
  args[0] = std::string("/localize_bag_probe");
  const bool ok = client.execute("getPid", args, result) && !client.isFault();
  client.close();
  return ok;
}

int freePort() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return -1;
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  addr.sin_port = 0;
  socklen_t len = sizeof(addr);
  int port = -1;
  if (bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) == 0 &&
      getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len) == 0)
    port = ntohs(addr.sin_port);
  close(fd);
  return port;
}

void stopPrivateMaster() {
  const pid_t pid = g_master_pid;
  if (pid <= 0) return;
  kill(pid, SIGINT);
  for (int i = 0; i < 100; ++i) {  // 5 s
    if (waitpid(pid, nullptr, WNOHANG) == pid) {
      g_master_pid = -1;
      return;
    }
    usleep(50000);
  }
  kill(pid, SIGKILL);
  waitpid(pid, nullptr, 0);
  g_master_pid = -1;
}

// Starts `rosmaster --core -p PORT` on a free port; sets ROS_MASTER_URI for this process.
std::string startPrivateMaster() {
  for (int attempt = 0; attempt < 3; ++attempt) {
    const int port = freePort();
    if (port <= 0) fail(1, "cannot find a free TCP port for a private rosmaster");
    const std::string uri = "http://localhost:" + std::to_string(port) + "/";
    const pid_t parent = getpid();
    const pid_t pid = fork();
    if (pid < 0) fail(1, std::string("cannot fork a private rosmaster: ") + std::strerror(errno));
    if (pid == 0) {
      // The master dies with this process, also when it is killed with SIGKILL: never an orphan.
      prctl(PR_SET_PDEATHSIG, SIGTERM);
      if (getppid() != parent) _exit(0);
      const int null_fd = open("/dev/null", O_RDWR);
      if (null_fd >= 0) {
        dup2(null_fd, 0), dup2(null_fd, 1), dup2(null_fd, 2);
      }
      setenv("ROS_MASTER_URI", uri.c_str(), 1);
      const std::string port_s = std::to_string(port);
      execlp("rosmaster", "rosmaster", "--core", "-p", port_s.c_str(), static_cast<char*>(nullptr));
      _exit(127);
    }
    g_master_pid = pid;
    for (int i = 0; i < 300; ++i) {  // 15 s
      int status = 0;
      if (waitpid(pid, &status, WNOHANG) == pid) {
        g_master_pid = -1;
        if (WIFEXITED(status) && WEXITSTATUS(status) == 127)
          fail(1, "no ROS master is reachable and rosmaster cannot be started (is ros-core installed, /usr/bin on PATH?)");
        break;  // port taken meanwhile: try another
      }
      if (masterReachable(uri, 0.2)) {
        setenv("ROS_MASTER_URI", uri.c_str(), 1);
        return uri;
      }
      usleep(50000);
    }
    stopPrivateMaster();
  }
  fail(1, "a private rosmaster did not come up within 15 s");
}

// ---- parameters --------------------------------------------------------------------------------

XmlRpc::XmlRpcValue toXmlRpc(const YAML::Node& node) {
  XmlRpc::XmlRpcValue v;
  if (node.IsMap()) {
    for (const auto& kv : node) v[kv.first.as<std::string>()] = toXmlRpc(kv.second);
    if (node.size() == 0) v.begin();  // an empty struct
  } else if (node.IsSequence()) {
    v.setSize(static_cast<int>(node.size()));
    for (std::size_t i = 0; i < node.size(); ++i) v[static_cast<int>(i)] = toXmlRpc(node[i]);
  } else if (node.IsScalar()) {
    const std::string s = node.Scalar();
    bool b;
    int i;
    double d;
    if (node.Tag() == "!") v = s;  // quoted: a string
    else if (YAML::convert<bool>::decode(node, b) && s != "0" && s != "1") v = b;
    else if (YAML::convert<int>::decode(node, i)) v = i;
    else if (YAML::convert<double>::decode(node, d)) v = d;
    else v = s;
  }
  return v;
}

// Loads a params file (top level keyed by nodelet name) into namespace ns.
void loadParams(const std::string& path, const std::string& ns) {
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const std::exception& e) {
    fail(2, "--params " + path + " does not parse as YAML: " + e.what());
  }
  if (root.IsNull()) return;
  if (!root.IsMap()) fail(2, "--params " + path + ": the top level must be a map keyed by nodelet name");
  for (const auto& kv : root) {
    const std::string key = kv.first.as<std::string>();
    ros::param::set(ros::names::append(ns, key), toXmlRpc(kv.second));
  }
}

std::string defaultParamsFile() {
  const std::string share = ros::package::getPath("ground_node_localization");
  // The package's share folder: the source folder in a devel space, share/ in an install space.
  if (!share.empty() && readable(share + "/config/default_params.yaml")) return share + "/config/default_params.yaml";
  return "";
}

// ---- camera_info beside the images -------------------------------------------------------------

// Streamed, not loaded: a 10-hour bag's camera_info would not fit in memory. Read ahead in bag time
// and kept in a window of a few seconds around the frame being played.
class CameraInfoStream {
 public:
  CameraInfoStream(rosbag::Bag& bag, const std::string& topic)
      : view_(bag, rosbag::TopicQuery(topic)), next_(view_.begin()) {}

  /// The camera_info stamped `stamp`, the image's bag time being `bag_time`; null when there is none.
  sensor_msgs::CameraInfoConstPtr find(const ros::Time& stamp, const ros::Time& bag_time) {
    const uint64_t window_ns = 2000000000ull;
    const uint64_t until_ns = std::max(stamp, bag_time).toNSec() + window_ns;
    for (; next_ != view_.end() && next_->getTime().toNSec() <= until_ns; ++next_)
      if (const auto info = next_->instantiate<sensor_msgs::CameraInfo>()) window_[info->header.stamp.toNSec()] = info;
    const uint64_t oldest_ns = stamp.toNSec() > window_ns ? stamp.toNSec() - window_ns : 0;
    window_.erase(window_.begin(), window_.lower_bound(oldest_ns));
    const auto found = window_.find(stamp.toNSec());
    return found == window_.end() ? nullptr : found->second;
  }

 private:
  rosbag::View view_;
  rosbag::View::iterator next_;
  std::map<uint64_t, sensor_msgs::CameraInfoConstPtr> window_;
};

// ---- recording ---------------------------------------------------------------------------------

using TfKey = std::tuple<std::string, std::string, uint64_t>;

class Recorder {
 public:
  Recorder(rosbag::Bag* bag) : bag_(bag) {}

  // A failed write (a full disk) is kept, not thrown: most writes run in subscriber callbacks. The play
  // loop sees failed() and stops; nothing is written after the first failure.
  template <class M>
  void write(const std::string& topic, const ros::Time& t, const M& msg) {
    std::lock_guard<std::mutex> lock(bag_mutex_);
    if (!write_error_.empty()) return;
    try {
      bag_->write(topic, t.isZero() ? ros::TIME_MIN : t, msg);
    } catch (const std::exception& e) {
      write_error_ = e.what();
      if (write_error_.empty()) write_error_ = "unknown error";
      failed_ = true;
    }
  }
  bool failed() const { return failed_; }
  std::string writeError() {
    std::lock_guard<std::mutex> lock(bag_mutex_);
    return write_error_;
  }

  // Input tf published to the pipeline: its /tf subscription sees it too and must not record it again.
  void markInputTf(const tf2_msgs::TFMessage& msg) {
    std::lock_guard<std::mutex> lock(tf_mutex_);
    for (const auto& t : msg.transforms)
      input_tf_.insert(TfKey(t.header.frame_id, t.child_frame_id, t.header.stamp.toNSec()));
  }

  void onTf(const tf2_msgs::TFMessageConstPtr& msg) {
    tf2_msgs::TFMessage out;
    {
      std::lock_guard<std::mutex> lock(tf_mutex_);
      for (const auto& t : msg->transforms) {
        const TfKey key(t.header.frame_id, t.child_frame_id, t.header.stamp.toNSec());
        // Recorded once: a transform re-sent with the same stamp is what tf itself ignores.
        if (!input_tf_.count(key) && output_tf_.insert(key).second) out.transforms.push_back(t);
      }
    }
    if (out.transforms.empty()) return;
    ++tf_out_;
    touch();
    write(tf_topic_, ros::Time::now(), out);
  }

  void onDetection(const ground_node_localization::NodeDetectionConstPtr& d) {
    write(detections_topic_, ros::Time::now(), *d);
    {
      std::lock_guard<std::mutex> lock(detection_mutex_);
      detected_.insert(d->header.stamp.toNSec());
      ++detections_;
      if (d->has_node) ++with_node_;
      if (d->identified_by == ground_node_localization::NodeDetection::IDENTIFIED_DECODED) ++decoded_;
      if (d->identified_by == ground_node_localization::NodeDetection::IDENTIFIED_PROJECTED) ++projected_;
    }
    touch();
    detection_cv_.notify_all();
  }

  template <class M>
  boost::function<void(const boost::shared_ptr<const M>&)> writer(const std::string& topic, std::atomic<long>* count) {
    return [this, topic, count](const boost::shared_ptr<const M>& m) {
      write(topic, ros::Time::now(), *m);
      if (count) ++*count;
      touch();
    };
  }

  // Waits in short slices, so that a signal (g_stop) ends the wait soon.
  bool waitForDetection(const ros::Time& stamp, double timeout_s) {
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
    std::unique_lock<std::mutex> lock(detection_mutex_);
    while (!detected_.count(stamp.toNSec()) && !g_stop && std::chrono::steady_clock::now() < deadline)
      detection_cv_.wait_for(lock, std::chrono::milliseconds(100));
    return detected_.count(stamp.toNSec()) > 0;
  }

  // Forgets what is older than `before_ns` (the frame waits and the tf keys), so that memory stays flat
  // over a long bag.
  void prune(uint64_t before_ns) {
    {
      std::lock_guard<std::mutex> lock(tf_mutex_);
      for (std::set<TfKey>* keys : {&input_tf_, &output_tf_})
        for (auto it = keys->begin(); it != keys->end();) it = std::get<2>(*it) < before_ns ? keys->erase(it) : ++it;
    }
    std::lock_guard<std::mutex> lock(detection_mutex_);
    detected_.erase(detected_.begin(), detected_.lower_bound(before_ns));
  }

  void touch() { last_output_wall_ = ros::WallTime::now().toSec(); }
  double lastOutputWall() const { return last_output_wall_; }

  std::string tf_topic_, detections_topic_;
  std::atomic<long> poses_{0}, candidates_{0}, keep_out_{0}, diagnostics_{0}, tf_out_{0};
  long detections_ = 0, with_node_ = 0, decoded_ = 0, projected_ = 0;
  std::mutex detection_mutex_;

 private:
  rosbag::Bag* bag_;
  std::mutex bag_mutex_;
  std::string write_error_;
  std::atomic<bool> failed_{false};
  std::mutex tf_mutex_;
  std::set<TfKey> input_tf_, output_tf_;
  std::condition_variable detection_cv_;
  std::set<uint64_t> detected_;
  std::atomic<double> last_output_wall_{0.0};
};

// ---- sim clock ---------------------------------------------------------------------------------

// /clock from bag time, in steps of at most max_step (rosbag play --clock publishes at 100 Hz), at
// least min_wall apart: the nodelets' sim-time timers (the tf re-broadcast at tf_rate) then see
// time advance as in live playback instead of in jumps (a jump of several periods makes roscpp fire
// a timer twice at one time: a repeated tf stamp).
class SimClock {
 public:
  SimClock(ros::Publisher* pub, double max_step_s, double min_wall_s)
      : pub_(pub), max_step_(max_step_s), min_wall_(min_wall_s) {}
  // Advances /clock to t (never backwards) and waits until this process's time has taken it.
  void set(const ros::Time& t) {
    while (current_ < t && !g_stop) {
      ros::Time next = t;
      if (!current_.isZero() && max_step_ > 0 && (t - current_).toSec() > max_step_)
        next = current_ + ros::Duration(max_step_);
      const double since = (ros::WallTime::now() - last_wall_).toSec();
      if (since < min_wall_) std::this_thread::sleep_for(std::chrono::duration<double>(min_wall_ - since));
      publish(next);
    }
  }
  ros::Time now() const { return current_; }

 private:
  void publish(const ros::Time& t) {
    current_ = t;
    rosgraph_msgs::Clock c;
    c.clock = t;
    pub_->publish(c);
    last_wall_ = ros::WallTime::now();
    const ros::WallTime deadline = last_wall_ + ros::WallDuration(2.0);
    while (ros::Time::now() < t && ros::WallTime::now() < deadline)
      std::this_thread::sleep_for(std::chrono::microseconds(20));
  }
  ros::Publisher* pub_;
  double max_step_, min_wall_;
  ros::Time current_;
  ros::WallTime last_wall_;
};

// One rewritten line on a terminal (frames done of total, rate, time left); elsewhere a line every 100
// frames; nothing with --quiet.
class Progress {
 public:
  Progress(bool quiet, std::size_t total)
      : quiet_(quiet), terminal_(isatty(fileno(stdout)) != 0), total_(total), start_(ros::WallTime::now()) {}

  void update(long done) {
    if (quiet_) return;
    const ros::WallTime now = ros::WallTime::now();
    if (terminal_ && (now - last_).toSec() < 0.25 && done < static_cast<long>(total_)) return;
    if (!terminal_ && done % 100 != 0) return;
    last_ = now;
    const double wall_s = std::max((now - start_).toSec(), 1e-9);
    const double rate = done / wall_s;
    const double left_s = rate > 0 ? (static_cast<double>(total_) - done) / rate : 0.0;
    char left[32];
    if (left_s >= 60)
      std::snprintf(left, sizeof(left), "%d min %02d s", static_cast<int>(left_s / 60), static_cast<int>(left_s) % 60);
    else
      std::snprintf(left, sizeof(left), "%.0f s", left_s);
    std::printf("%slocalize_bag: %ld / %zu frames, %.1f frames/s, %s left%s", terminal_ ? "\r" : "", done, total_,
                rate, left, terminal_ ? "\x1b[K" : "\n");
    drawn_ = terminal_;
    std::fflush(stdout);
  }
  /// Ends the rewritten line before anything else is printed.
  void interrupt() {
    if (!drawn_) return;
    std::printf("\n");
    std::fflush(stdout);
    drawn_ = false;
  }

 private:
  bool quiet_, terminal_;
  std::size_t total_;
  ros::WallTime start_, last_;
  bool drawn_ = false;
};

// "/camera/image_raw/compressed" and "/camera/image_raw" -> "/camera/camera_info" (image_transport's rule).
std::string cameraInfoTopicOf(const std::string& image_topic) {
  const std::string base = ground_node_localization::baseImageTopic(image_topic);
  const std::size_t slash = base.rfind('/');
  return (slash == std::string::npos || slash == 0 ? std::string() : base.substr(0, slash)) + "/camera_info";
}

}  // namespace

int main(int argc, char** argv) {
  namespace po = ground_node_localization::tool_options::po;
  using ground_node_localization::tool_options::ranged;
  using ground_node_localization::tool_options::rangedInteger;
  std::string node_map_path, out_path, params_path, tf_mode, camera, image_topic_option, summary_path;
  std::vector<std::string> inputs;
  double lookahead_s = -1.0, frame_timeout_s = 10.0, clock_step_s = 0.01;
  long long loops = 1;
  bool use_master = false, private_master = false, quiet = false;
  po::options_description options("options", 120);
  options.add_options()
      ("node-map", po::value(&node_map_path)->value_name("FILE"), "the node map YAML (required)")
      ("out", po::value(&out_path)->value_name("FILE"), "the output bag (required; overwritten)")
      ("params", po::value(&params_path)->value_name("FILE"),
       "parameters keyed by nodelet name, as localization.launch's params:=FILE (loaded over the package's "
       "config/default_params.yaml)")
      ("tf-mode", po::value(&tf_mode)->value_name("MODE")->default_value("map_to_odom"),
       "map_to_odom, map_to_base or none")
      ("camera", po::value(&camera)->value_name("NAME")->default_value("camera"),
       "camera namespace in the bag: /NAME/image_raw, /NAME/camera_info")
      ("image-topic", po::value(&image_topic_option)->value_name("TOPIC"),
       "the images, sensor_msgs/Image or sensor_msgs/CompressedImage (JPEG/PNG, e.g. /camera/image_raw/compressed); "
       "camera_info is read beside it (/camera/camera_info) [/CAMERA/image_raw]")
      ("lookahead", ranged(&lookahead_s, 0.0, 1e6, "lookahead")->value_name("S"),
       "non-image messages published up to image stamp + S before waiting for the frame "
       "[max(0.3, pose_estimator odometry_timeout + 0.1)]")
      ("frame-timeout", ranged(&frame_timeout_s, 0.0, 1e6, "frame-timeout")->value_name("S")->default_value(10.0),
       "wall seconds to wait for a frame's NodeDetection before the clock is stepped to free it")
      ("clock-step", ranged(&clock_step_s, 0.0, 1e6, "clock-step")->value_name("S")->default_value(0.01),
       "largest step of /clock, sim seconds (0: jump to each message's time)")
      ("loops", rangedInteger(&loops, 1, 1000000, "loops")->value_name("N")->default_value(1),
       "play IN.bag N times, every stamp shifted by the bag's length per lap, so that time runs on (a soak test: "
       "memory and queues must stay flat)")
      ("master", po::bool_switch(&use_master),
       "use the ROS master at ROS_MASTER_URI instead of a private one; still nothing global is written (every "
       "name lies under /localize_bag_<pid>, whose parameters are deleted at the end)")
      ("private-master", po::bool_switch(&private_master), "start a private rosmaster (the default)")
      ("summary-json", po::value(&summary_path)->value_name("FILE"), "also write the summary as a JSON object")
      ("quiet", po::bool_switch(&quiet), "only the summary line");
  po::options_description hidden;
  hidden.add_options()("input", po::value(&inputs));
  po::positional_options_description positional;
  positional.add("input", -1);
  const auto parsed = ground_node_localization::tool_options::parseOrExit(
      "localize_bag", argc, argv, options, hidden, positional, kUsage, kEpilog, true);

  // ---- everything after this point ends through the cleanup below ----
  int exit_code = 0;
  std::string in_path;
  std::unique_ptr<rosbag::Bag> out;
  rosbag::Bag in;
  bool ros_initialized = false;
  // Held until the cleanup: roscpp shuts down when its last NodeHandle goes, and the cleanup still talks
  // to the master.
  std::unique_ptr<ros::NodeHandle> ros_alive;
  std::string private_ns, master_description = "private", play_error;
  nlohmann::json summary = nlohmann::json::object();
  struct sigaction action {};
  action.sa_handler = onSignal;
  sigemptyset(&action.sa_mask);
  for (int signal_number : {SIGINT, SIGTERM, SIGHUP}) sigaction(signal_number, &action, nullptr);
  signal(SIGPIPE, SIG_IGN);  // a closed stdout pipe is a failed write, not a death without cleanup
  signal(SIGXFSZ, SIG_IGN);  // a file size limit too: the bag's write fails (EFBIG) and is reported
  try {
    if (inputs.size() > 1) fail(2, "one input bag only ('" + inputs[0] + "' and '" + inputs[1] + "' given)");
    if (inputs.empty()) fail(2, "no input bag given (see --help)");
    in_path = inputs[0];
    if (node_map_path.empty()) fail(2, "--node-map NODES.yaml is required (see --help)");
    if (out_path.empty()) fail(2, "--out OUT.bag is required (see --help)");
    if (use_master && private_master) fail(2, "--master and --private-master exclude each other");
    if (tf_mode != "map_to_odom" && tf_mode != "map_to_base" && tf_mode != "none")
      fail(2, "--tf-mode '" + tf_mode + "': must be map_to_odom, map_to_base or none");
    if (camera.empty() || camera.find_first_of(" \t") != std::string::npos)
      fail(2, "--camera '" + camera + "' is not a name");
    if (!params_path.empty() && !readable(params_path)) fail(1, "cannot read --params " + params_path);
    if (!params_path.empty()) {
      // The check each nodelet makes under localization.launch, before anything starts.
      std::string errors;
      for (const std::string& e : ground_node_localization::checkParamFile(
               params_path, ground_node_localization::pipelineParamSchema()))
        errors += "\n  " + e;
      if (!errors.empty()) fail(2, "--params " + params_path + " does not validate:" + errors);
    }
    if (!readable(node_map_path)) fail(1, "cannot read the node map " + node_map_path);
    try {
      ground_node_localization::NodeMap::loadFile(node_map_path);
    } catch (const std::exception& e) {
      fail(1, std::string("node map does not validate: ") + e.what());
    }
    {
      struct stat a{}, b{};
      if (stat(in_path.c_str(), &a) == 0 && stat(out_path.c_str(), &b) == 0 && a.st_ino == b.st_ino &&
          a.st_dev == b.st_dev)
        fail(2, "--out is the input bag");
    }
    if (!readable(in_path)) fail(1, "cannot read input bag " + in_path);

    std::string image_topic = image_topic_option.empty() ? "/" + camera + "/image_raw" : image_topic_option;
    if (image_topic.empty() || image_topic[0] != '/') image_topic = "/" + image_topic;
    const std::string info_topic = cameraInfoTopicOf(image_topic);
    bool compressed = false;
    std::size_t image_count = 0;
    ros::Time bag_begin, bag_end;
    std::set<std::string> skipped_topics;
    try {
      in.open(in_path, rosbag::bagmode::Read);
      rosbag::View all(in);
      if (all.size() == 0) fail(1, "input bag " + in_path + " holds no messages");
      bag_begin = all.getBeginTime();
      bag_end = all.getEndTime();
      std::string image_type, alternatives;
      for (const rosbag::ConnectionInfo* c : all.getConnections()) {
        if (c->topic == image_topic) image_type = c->datatype;
        else if (c->datatype == "sensor_msgs/Image" || c->datatype == "sensor_msgs/CompressedImage")
          alternatives += (alternatives.empty() ? "" : ", ") + c->topic + " (" + c->datatype + ")";
      }
      if (image_type.empty())
        fail(1, "input bag " + in_path + " has no " + image_topic + " (see --camera, --image-topic)" +
                    (alternatives.empty() ? std::string() : "; its images: " + alternatives));
      if (image_type == "sensor_msgs/CompressedImage") compressed = true;
      else if (image_type != "sensor_msgs/Image")
        fail(1, image_topic + " in " + in_path + " is " + image_type + ", not sensor_msgs/Image or CompressedImage");
      rosbag::View images(in, rosbag::TopicQuery(image_topic));
      image_count = images.size();
      if (image_count == 0) fail(1, "input bag " + in_path + " has no message on " + image_topic);
    } catch (const rosbag::BagException& e) {
      fail(1, "cannot read input bag " + in_path + ": " + e.what() +
                  (std::string(e.what()).find("unindexed") != std::string::npos
                       ? " (run `rosbag reindex " + in_path + "`)"
                       : ""));
    }
    try {
      out.reset(new rosbag::Bag);
      out->open(out_path, rosbag::bagmode::Write);
    } catch (const rosbag::BagException& e) {
      out.release();  // never destroyed: its destructor would close it, throw again and abort
      fail(1, "cannot write " + out_path + ": " + e.what() + (errno == ENOSPC ? " (the disk is full)" : ""));
    }

    // ---- master and ROS ----
    const char* env_uri = std::getenv("ROS_MASTER_URI");
    const std::string master_uri = env_uri && *env_uri ? env_uri : "http://localhost:11311/";
    if (use_master) {
      if (!masterReachable(master_uri, 2.0)) fail(1, "--master: no ROS master answers at " + master_uri);
      master_description = master_uri;
    } else {
      const std::string uri = startPrivateMaster();
      if (!quiet) std::printf("localize_bag: started a private rosmaster at %s\n", uri.c_str());
      std::fflush(stdout);
    }
    if (g_stop) fail(130, "interrupted");
    private_ns = "/localize_bag_" + std::to_string(getpid());
    ros::M_string remappings;
    for (const std::string& a : parsed.ros_arguments) {
      const std::size_t at = a.find(":=");
      if (at != std::string::npos) remappings[a.substr(0, at)] = a.substr(at + 2);
    }
    // The global names this process would otherwise use, moved into its own namespace. roscpp resolves
    // (and so remaps) parameter names too: /use_sim_time here is private_ns/use_sim_time.
    remappings["__ns"] = private_ns;
    for (const char* global : {"/clock", "/use_sim_time", "/tf", "/tf_static", "/diagnostics", "/rosout"})
      remappings[global] = private_ns + global;
    ros::init(remappings, "localize_bag", ros::init_options::NoSigintHandler);
    ros_initialized = true;
    if (!ros::master::check()) fail(1, "the ROS master at " + ros::master::getURI() + " does not answer");
    // Sim time before the first node handle: ros::Time takes it at start-up.
    ros::param::set("/use_sim_time", true);
    ros_alive.reset(new ros::NodeHandle);
    const std::string ns = ros::this_node::getNamespace();
    const std::string defaults = defaultParamsFile();
    if (!defaults.empty()) loadParams(defaults, ns);
    if (!params_path.empty()) loadParams(params_path, ns);
    const std::string detector_name = ros::names::append(ns, "node_detector");
    const std::string reader_name = ros::names::append(ns, "code_reader");
    const std::string estimator_name = ros::names::append(ns, "pose_estimator");
    // The site's file was checked above (all sections), so the stages get no ~params_file to check again.
    for (const std::string& stage : {detector_name, reader_name, estimator_name})
      ros::param::set(stage + "/node_map", node_map_path);
    ros::param::set(estimator_name + "/tf_mode", tf_mode);
    // Compressed images go to NodeDetector as they are: it decodes them as live (image_transport compressed).
    ros::param::set(detector_name + "/image_transport", std::string(compressed ? "compressed" : "raw"));
    double odometry_timeout_s = 0.2;
    ros::param::get(estimator_name + "/odometry_timeout", odometry_timeout_s);
    if (lookahead_s < 0) lookahead_s = std::max(0.3, odometry_timeout_s + 0.1);

    ros::NodeHandle nh;
    // The global queue: this process's /clock subscription (ros::Time) and the recording subscribers.
    // The nodelets' own queues run on nodelet::Loader's worker threads.
    ros::AsyncSpinner spinner(2);
    spinner.start();
    ros::Publisher clock_pub = nh.advertise<rosgraph_msgs::Clock>("/clock", 10);
    SimClock clock(&clock_pub, clock_step_s, 0.0005);
    clock.set(bag_begin);  // the nodelets' timers start from bag time

    // Recorded under the interface's names (the private namespace is this run's business only).
    Recorder recorder(out.get());
    recorder.tf_topic_ = "/tf";
    recorder.detections_topic_ = "/ground_node/detections";
    const std::string pose_topic = "/ground_node/pose";
    const std::string candidates_topic = "/ground_node/pose_candidates";
    const std::string keep_out_topic = "/ground_node/keep_out";
    std::vector<ros::Subscriber> subs;
    subs.push_back(nh.subscribe<ground_node_localization::NodeDetection>(
        "ground_node/detections", 10000, &Recorder::onDetection, &recorder));
    subs.push_back(nh.subscribe<geometry_msgs::PoseWithCovarianceStamped>(
        "ground_node/pose", 10000,
        recorder.writer<geometry_msgs::PoseWithCovarianceStamped>(pose_topic, &recorder.poses_)));
    subs.push_back(nh.subscribe<geometry_msgs::PoseArray>(
        "ground_node/pose_candidates", 10000,
        recorder.writer<geometry_msgs::PoseArray>(candidates_topic, &recorder.candidates_)));
    subs.push_back(nh.subscribe<geometry_msgs::PolygonStamped>(
        "ground_node/keep_out", 10000, recorder.writer<geometry_msgs::PolygonStamped>(keep_out_topic, &recorder.keep_out_)));
    subs.push_back(nh.subscribe<diagnostic_msgs::DiagnosticArray>(
        "/diagnostics", 10000, recorder.writer<diagnostic_msgs::DiagnosticArray>("/diagnostics", &recorder.diagnostics_)));
    subs.push_back(nh.subscribe<tf2_msgs::TFMessage>("/tf", 10000, &Recorder::onTf, &recorder));

    const std::string image_pub_topic = compressed ? "camera/image_raw/compressed" : "camera/image_raw";
    ros::Publisher image_pub = compressed ? nh.advertise<sensor_msgs::CompressedImage>(image_pub_topic, 5)
                                          : nh.advertise<sensor_msgs::Image>(image_pub_topic, 5);
    ros::Publisher info_pub = nh.advertise<sensor_msgs::CameraInfo>("camera/camera_info", 5);
    ros::Publisher tf_pub = nh.advertise<tf2_msgs::TFMessage>("/tf", 100);
    ros::Publisher tf_static_pub = nh.advertise<tf2_msgs::TFMessage>("/tf_static", 10, true);
    ros::Publisher odom_pub = nh.advertise<nav_msgs::Odometry>("vo/odom", 100);
    ros::Publisher initialpose_pub = nh.advertise<geometry_msgs::PoseWithCovarianceStamped>("initialpose", 10);

    // ---- the nodelets, in this process ----
    long frames = 0, missing = 0, freed_by_clock = 0, without_info = 0;
    double wall = 0.0;
    {
      nodelet::Loader loader(false);  // its own worker threads run the nodelets' callback queues
      const nodelet::M_string remap;
      const nodelet::V_string my_argv;
      for (const auto& stage : std::vector<std::pair<std::string, std::string>>{
               {detector_name, "ground_node_localization/NodeDetector"},
               {reader_name, "ground_node_localization/CodeReader"},
               {estimator_name, "ground_node_localization/PoseEstimator"}}) {
        if (!loader.load(stage.first, stage.second, remap, my_argv))
          fail(1, "cannot load " + stage.second + " as " + stage.first +
                      " (see the error above; is the package's devel space sourced?)");
      }
      // NodeDetector subscribes to the camera once CodeReader listens (lazy): wait for that.
      const ros::WallTime connect_deadline = ros::WallTime::now() + ros::WallDuration(20.0);
      while (!g_stop && ros::WallTime::now() < connect_deadline &&
             (image_pub.getNumSubscribers() == 0 || info_pub.getNumSubscribers() == 0 ||
              subs[0].getNumPublishers() == 0))
        ros::WallDuration(0.01).sleep();
      if (g_stop) fail(130, "interrupted before the first frame");
      if (image_pub.getNumSubscribers() == 0)
        fail(1, "NodeDetector never subscribed to " + nh.resolveName(image_pub_topic));
      ros::WallDuration(0.2).sleep();

      const ros::WallTime wall_start = ros::WallTime::now();
      std::vector<std::string> other_topics;
      {
        rosbag::View all(in);
        std::set<std::string> topics;
        for (const rosbag::ConnectionInfo* c : all.getConnections())
          if (c->topic != image_topic && c->topic != info_topic) topics.insert(c->topic);
        other_topics.assign(topics.begin(), topics.end());
      }
      Progress progress(quiet, image_count * static_cast<std::size_t>(loops));
      // --loops: lap k plays every message with its stamps (and bag time) shifted by k laps, so that
      // time never goes back; the latched /tf_static and initialpose only in the first.
      const ros::Duration lap_length = (bag_end - bag_begin) + ros::Duration(0.1);
      try {
        for (long lap = 0; lap < loops && !g_stop && !recorder.failed(); ++lap) {
          const ros::Duration shift(lap_length.toSec() * static_cast<double>(lap));
          rosbag::View images(in, rosbag::TopicQuery(image_topic));
          CameraInfoStream infos(in, info_topic);
          rosbag::View others(in, rosbag::TopicQuery(other_topics));
          rosbag::View::iterator other_it = others.begin();

          // Publishes every non-image message with bag time <= until, the clock following each.
          auto advanceOthers = [&](const ros::Time& until) {
            for (; other_it != others.end() && !g_stop; ++other_it) {
              const rosbag::MessageInstance& m = *other_it;
              const ros::Time t = m.getTime() + shift;
              if (t > until) break;
              clock.set(t);
              const std::string& topic = m.getTopic();
              if (topic == "/tf" || topic == "/tf_static") {
                tf2_msgs::TFMessageConstPtr tf = m.instantiate<tf2_msgs::TFMessage>();
                if (!tf) continue;
                if (lap > 0 && topic == "/tf_static") continue;  // latched: once is enough
                if (lap > 0) {
                  tf2_msgs::TFMessagePtr shifted(new tf2_msgs::TFMessage(*tf));
                  for (auto& transform : shifted->transforms) transform.header.stamp += shift;
                  tf = shifted;
                }
                recorder.write(topic, t, *tf);  // the copy for evaluation
                if (topic == "/tf") {
                  recorder.markInputTf(*tf);
                  tf_pub.publish(tf);
                } else {
                  tf_static_pub.publish(tf);
                }
              } else if (topic == "/ground_truth/pose") {
                if (lap == 0) {
                  recorder.write(topic, t, m);  // copied, never shown to the pipeline
                } else if (const auto p = m.instantiate<geometry_msgs::PoseStamped>()) {
                  geometry_msgs::PoseStamped shifted = *p;
                  shifted.header.stamp += shift;
                  recorder.write(topic, t, shifted);
                }
              } else if (m.getDataType() == "nav_msgs/Odometry") {
                if (const nav_msgs::OdometryConstPtr o = m.instantiate<nav_msgs::Odometry>()) {
                  nav_msgs::OdometryPtr shifted(new nav_msgs::Odometry(*o));
                  shifted->header.stamp += shift;
                  odom_pub.publish(shifted);
                }
              } else if (topic == "/initialpose") {
                if (lap > 0) continue;
                if (const auto p = m.instantiate<geometry_msgs::PoseWithCovarianceStamped>()) initialpose_pub.publish(p);
              } else if (skipped_topics.insert(topic).second && !quiet) {
                progress.interrupt();
                std::printf("localize_bag: %s (%s) is not an input of the pipeline: not played\n", topic.c_str(),
                            m.getDataType().c_str());
              }
            }
          };

          for (const rosbag::MessageInstance& m : images) {
            if (g_stop || recorder.failed()) break;
            // The image as recorded, its stamps shifted on later laps; handed over as a ConstPtr.
            sensor_msgs::ImageConstPtr raw_image;
            sensor_msgs::CompressedImageConstPtr compressed_image;
            ros::Time bag_stamp;
            if (compressed) {
              compressed_image = m.instantiate<sensor_msgs::CompressedImage>();
              if (!compressed_image) continue;
              bag_stamp = compressed_image->header.stamp;
              if (lap > 0) {
                sensor_msgs::CompressedImagePtr shifted(new sensor_msgs::CompressedImage(*compressed_image));
                shifted->header.stamp += shift;
                compressed_image = shifted;
              }
            } else {
              raw_image = m.instantiate<sensor_msgs::Image>();
              if (!raw_image) continue;
              bag_stamp = raw_image->header.stamp;
              if (lap > 0) {
                sensor_msgs::ImagePtr shifted(new sensor_msgs::Image(*raw_image));
                shifted->header.stamp += shift;
                raw_image = shifted;
              }
            }
            const ros::Time stamp = bag_stamp + shift;
            const ros::Time horizon = std::max(stamp, m.getTime() + shift) + ros::Duration(lookahead_s);
            advanceOthers(horizon);
            clock.set(horizon);
            const sensor_msgs::CameraInfoConstPtr info = infos.find(bag_stamp, m.getTime());
            if (info) {
              if (lap == 0) {
                info_pub.publish(info);
              } else {
                sensor_msgs::CameraInfoPtr shifted(new sensor_msgs::CameraInfo(*info));
                shifted->header.stamp += shift;
                info_pub.publish(shifted);
              }
            } else {
              ++without_info;
            }
            if (compressed) image_pub.publish(compressed_image);
            else image_pub.publish(raw_image);
            ++frames;
            if (!recorder.waitForDetection(stamp, frame_timeout_s) && !g_stop) {
              // Something waits on sim time: step the clock to free the frame.
              bool freed = false;
              for (int step = 0; step < 40 && !freed && !g_stop; ++step) {
                clock.set(clock.now() + ros::Duration(0.05));
                freed = recorder.waitForDetection(stamp, 0.25);
              }
              progress.interrupt();
              if (freed) {
                ++freed_by_clock;
                std::fprintf(stderr,
                             "localize_bag: frame %ld (stamp %.3f) finished only after the clock was stepped to %.3f\n",
                             frames, stamp.toSec(), clock.now().toSec());
              } else if (!g_stop) {
                ++missing;
                std::fprintf(stderr, "localize_bag: frame %ld (stamp %.3f): no NodeDetection after %.0f s and 2 s of "
                                     "sim time; continuing\n", frames, stamp.toSec(), frame_timeout_s);
              }
            }
            if (frames % 100 == 0) recorder.prune((stamp - ros::Duration(60.0)).toNSec());
            progress.update(frames);
          }
          if (!g_stop && !recorder.failed()) advanceOthers(ros::TIME_MAX);  // the rest of the lap
        }
      } catch (const std::exception& e) {
        // rosbag::BagException (a corrupt chunk, a read error) or a message that does not deserialize.
        play_error = std::string("cannot read input bag ") + in_path + " after " + std::to_string(frames) +
                     " frames: " + e.what() + " (corrupt or truncated?)";
      }
      progress.interrupt();
      // The rest of the bag, then a second of sim time for the last corrections (tf timer), then drain.
      if (!g_stop && play_error.empty() && !recorder.failed()) {
        const ros::Time end =
            std::max(clock.now(), bag_end + ros::Duration(lap_length.toSec() * static_cast<double>(loops - 1))) +
            ros::Duration(1.0);
        while (clock.now() < end && !g_stop) {
          clock.set(clock.now() + ros::Duration(1.0 / 30.0));
          ros::WallDuration(0.002).sleep();
        }
      }
      const ros::WallTime drain_deadline = ros::WallTime::now() + ros::WallDuration(5.0);
      while (!g_stop && ros::WallTime::now() < drain_deadline &&
             ros::WallTime::now().toSec() - recorder.lastOutputWall() < 0.3)
        ros::WallDuration(0.05).sleep();
      wall = (ros::WallTime::now() - wall_start).toSec();
      loader.clear();
      for (ros::Subscriber& sub : subs) sub.shutdown();
    }
    spinner.stop();

    long detections, with_node, decoded, projected;
    {
      std::lock_guard<std::mutex> lock(recorder.detection_mutex_);
      detections = recorder.detections_, with_node = recorder.with_node_, decoded = recorder.decoded_,
      projected = recorder.projected_;
    }
    std::printf("localize_bag: %s -> %s: frames %ld, detections %ld (with a node %ld, decoded %ld, projected %ld), "
                "poses %ld, candidates %ld, keep_out %ld, tf %ld, missing detections %ld%s, wall %.1f s, %.2f frames/s\n",
                in_path.c_str(), out_path.c_str(), frames, detections, with_node, decoded, projected,
                static_cast<long>(recorder.poses_), static_cast<long>(recorder.candidates_),
                static_cast<long>(recorder.keep_out_), static_cast<long>(recorder.tf_out_), missing,
                freed_by_clock ? (", " + std::to_string(freed_by_clock) + " freed by stepping the clock").c_str() : "",
                wall, frames / std::max(wall, 1e-9));
    std::fflush(stdout);
    if (without_info && !quiet)
      std::printf("localize_bag: %ld images had no camera_info of the same stamp on %s\n", without_info,
                  info_topic.c_str());
    summary = {{"input", in_path},
               {"output", out_path},
               {"image_topic", image_topic},
               {"camera_info_topic", info_topic},
               {"compressed", compressed},
               {"master", master_description},
               {"frames", frames},
               {"images", image_count * static_cast<std::size_t>(loops)},
               {"detections", detections},
               {"detections_with_node", with_node},
               {"decoded", decoded},
               {"projected", projected},
               {"poses", static_cast<long>(recorder.poses_)},
               {"candidates", static_cast<long>(recorder.candidates_)},
               {"keep_out", static_cast<long>(recorder.keep_out_)},
               {"tf", static_cast<long>(recorder.tf_out_)},
               {"missing_detections", missing},
               {"freed_by_clock", freed_by_clock},
               {"images_without_camera_info", without_info},
               {"wall_s", wall},
               {"frames_per_s", frames / std::max(wall, 1e-9)}};
    if (!play_error.empty()) fail(1, play_error);
    if (recorder.failed())
      fail(1, "cannot write " + out_path + ": " + recorder.writeError() +
                  " (is the disk full?); it holds what was done");
    if (g_stop) fail(130, "interrupted; " + out_path + " holds what was done");
  } catch (const Failure& f) {
    std::fflush(stdout);
    std::fprintf(stderr, "localize_bag: %s\n", f.reason.c_str());
    exit_code = f.code;
    summary["error"] = f.reason;
  } catch (const std::exception& e) {
    std::fflush(stdout);
    std::fprintf(stderr, "localize_bag: unexpected error: %s\n", e.what());
    exit_code = 1;
    summary["error"] = std::string("unexpected error: ") + e.what();
  }

  // ---- cleanup, on every path ----
  if (ros_initialized) {
    // On a shared master: this run's parameters go (its namespace holds nothing else).
    if (use_master && ros::isStarted() && !private_ns.empty()) {
      try {
        if (!ros::param::del(private_ns) && ros::param::has(private_ns))
          std::fprintf(stderr, "localize_bag: could not delete the parameters under %s on the master\n",
                       private_ns.c_str());
      } catch (...) {
      }
    }
    ros_alive.reset();
    ros::shutdown();
  }
  if (out) {
    try {
      out->close();  // writes the index
    } catch (const std::exception& e) {
      std::fprintf(stderr, "localize_bag: %s is not closed properly (%s): run `rosbag reindex %s`\n", out_path.c_str(),
                   e.what(), out_path.c_str());
      out.release();  // never closed again by its destructor, which would throw out of it
      if (!exit_code) exit_code = 1;
    }
  }
  try {
    in.close();
  } catch (...) {
  }
  stopPrivateMaster();
  if (!summary_path.empty()) {
    summary["exit_code"] = exit_code;
    if (!summary.contains("error")) summary["error"] = nullptr;
    std::ofstream file(summary_path);
    // Replaced, not thrown on: a path or payload in another encoding stays valid UTF-8.
    file << summary.dump(2, ' ', false, nlohmann::json::error_handler_t::replace) << "\n";
    if (!file) {
      std::fprintf(stderr, "localize_bag: cannot write --summary-json %s\n", summary_path.c_str());
      if (!exit_code) exit_code = 1;
    }
  }
  return exit_code;
}
