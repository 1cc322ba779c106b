// The simulate tool's bag against interface.md: topics, types, frames, latching, rates, stamps,
// the files beside it, the error amounts, determinism and argument errors. Reads the bag with the
// rosbag C++ API (no roscore).
#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <map>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include <geometry_msgs/PoseStamped.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <yaml-cpp/yaml.h>
#include <nav_msgs/Odometry.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <sensor_msgs/CameraInfo.h>
#include <sensor_msgs/Image.h>
#include <tf2_msgs/TFMessage.h>

#include "ground_node_localization/node_map.h"
#include "ground_node_localization/sim/datamatrix.h"
#include "ground_node_localization/sim/statistics.h"
#include "ground_node_localization/sim/walker.h"

namespace sim = ground_node_localization::sim;

namespace {

constexpr double kDeg = M_PI / 180.0;

std::string readFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

int run(const std::string& arguments, const std::string& stdout_path, const std::string& stderr_path) {
  const std::string command =
      std::string(SIMULATE_EXECUTABLE) + " " + arguments + " >" + stdout_path + " 2>" + stderr_path;
  const int status = std::system(command.c_str());
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

sim::Pose toPose(const geometry_msgs::Transform& t) {
  return sim::Pose::fromQuaternion({t.translation.x, t.translation.y, t.translation.z}, t.rotation.x, t.rotation.y,
                                   t.rotation.z, t.rotation.w);
}

// One generated bag shared by the tests of this file (the simulator runs once, small images).
class SimBag : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    char pattern[] = "/tmp/test_sim_bag_XXXXXX";
    dir_ = mkdtemp(pattern);
    const std::string common = "--scenario slow --seed 5 --duration 3 --width 320 --height 256 --focal 600 --quiet";
    exit_a_ = run(common + " --out " + dir_ + "/a.bag", dir_ + "/a.out", dir_ + "/a.err");
    // b renders one frame at a time, a two at once (the default --threads): the same bytes either way.
    exit_b_ = run(common + " --threads 1 --out " + dir_ + "/b.bag", dir_ + "/b.out", dir_ + "/b.err");
  }
  static void TearDownTestSuite() { std::system(("rm -rf " + dir_).c_str()); }

  static std::string dir_;
  static int exit_a_, exit_b_;
};
std::string SimBag::dir_;
int SimBag::exit_a_ = -1, SimBag::exit_b_ = -1;


// A _planted.csv holding its header and exactly one row: true_id, shown_id.
::testing::AssertionResult readOnePlantedRow(const std::string& path, long long* true_id, long long* shown_id) {
  std::ifstream planted(path);
  std::string line;
  if (!std::getline(planted, line) || line != "true_id,shown_id")
    return ::testing::AssertionFailure() << path << ": header '" << line << "'";
  if (!std::getline(planted, line) || std::sscanf(line.c_str(), "%lld,%lld", true_id, shown_id) != 2)
    return ::testing::AssertionFailure() << path << ": row '" << line << "'";
  if (std::getline(planted, line)) return ::testing::AssertionFailure() << path << ": more than one row";
  return ::testing::AssertionSuccess();
}

}  // namespace

TEST_F(SimBag, TopicsTypesAndFrames) {
  ASSERT_EQ(exit_a_, 0) << readFile(dir_ + "/a.err");
  rosbag::Bag bag(dir_ + "/a.bag");
  rosbag::View view(bag);
  std::map<std::string, std::string> types;
  for (const rosbag::ConnectionInfo* c : view.getConnections()) types[c->topic] = c->datatype;
  const std::map<std::string, std::string> expected = {{"/camera/image_raw", "sensor_msgs/Image"},
                                                       {"/camera/camera_info", "sensor_msgs/CameraInfo"},
                                                       {"/tf", "tf2_msgs/TFMessage"},
                                                       {"/tf_static", "tf2_msgs/TFMessage"},
                                                       {"/vo/odom", "nav_msgs/Odometry"},
                                                       {"/ground_truth/pose", "geometry_msgs/PoseStamped"}};
  EXPECT_EQ(types, expected);
  for (const rosbag::MessageInstance& m : rosbag::View(bag, rosbag::TopicQuery(std::string("/camera/image_raw")))) {
    const auto image = m.instantiate<sensor_msgs::Image>();
    ASSERT_TRUE(image);
    EXPECT_EQ(image->header.frame_id, "down_camera_optical");
    EXPECT_EQ(image->encoding, "mono8");
    EXPECT_EQ(image->width, 320u);
    EXPECT_EQ(image->height, 256u);
    EXPECT_EQ(image->step, 320u);
    EXPECT_EQ(image->data.size(), 320u * 256u);
    EXPECT_EQ(m.getTime(), image->header.stamp);
  }
  for (const rosbag::MessageInstance& m : rosbag::View(bag, rosbag::TopicQuery(std::string("/tf")))) {
    const auto tf = m.instantiate<tf2_msgs::TFMessage>();
    ASSERT_EQ(tf->transforms.size(), 1u);
    EXPECT_EQ(tf->transforms[0].header.frame_id, "odom");
    EXPECT_EQ(tf->transforms[0].child_frame_id, "vest");
  }
  for (const rosbag::MessageInstance& m : rosbag::View(bag, rosbag::TopicQuery(std::string("/vo/odom")))) {
    const auto odom = m.instantiate<nav_msgs::Odometry>();
    EXPECT_EQ(odom->header.frame_id, "odom");
    EXPECT_EQ(odom->child_frame_id, "vest");
  }
  for (const rosbag::MessageInstance& m : rosbag::View(bag, rosbag::TopicQuery(std::string("/ground_truth/pose"))))
    EXPECT_EQ(m.instantiate<geometry_msgs::PoseStamped>()->header.frame_id, "map");
  bag.close();
}

TEST_F(SimBag, TfStaticIsLatchedAndTheMountIsOffByTheDefaultAmounts) {
  ASSERT_EQ(exit_a_, 0);
  rosbag::Bag bag(dir_ + "/a.bag");
  rosbag::View view(bag, rosbag::TopicQuery(std::string("/tf_static")));
  ASSERT_EQ(view.size(), 1u);
  const rosbag::ConnectionInfo* connection = view.getConnections().at(0);
  ASSERT_TRUE(connection->header);
  EXPECT_EQ(connection->header->at("latching"), "1");
  const auto message = view.begin()->instantiate<tf2_msgs::TFMessage>();
  ASSERT_EQ(message->transforms.size(), 1u);
  EXPECT_EQ(message->transforms[0].header.frame_id, "vest");
  EXPECT_EQ(message->transforms[0].child_frame_id, "down_camera_optical");
  const sim::Pose published = toPose(message->transforms[0].transform), truth = sim::referenceMount();
  EXPECT_NEAR(cv::norm(published.t - truth.t), 0.005, 1e-6);
  EXPECT_NEAR(sim::rotationAngle(published.R, truth.R), 0.3 * kDeg, 1e-5);
  bag.close();
}

TEST_F(SimBag, RatesAndMidExposureStamps) {
  ASSERT_EQ(exit_a_, 0);
  rosbag::Bag bag(dir_ + "/a.bag");
  const auto stamps = [&](const std::string& topic) {
    std::vector<double> out;
    for (const rosbag::MessageInstance& m : rosbag::View(bag, rosbag::TopicQuery(topic)))
      out.push_back(m.getTime().toSec());
    return out;
  };
  const std::vector<double> images = stamps("/camera/image_raw"), infos = stamps("/camera/camera_info");
  const std::vector<double> tf = stamps("/tf"), odom = stamps("/vo/odom"), truth = stamps("/ground_truth/pose");
  ASSERT_EQ(images.size(), 45u);  // 3 s at 15 Hz
  EXPECT_EQ(infos, images);
  for (std::size_t k = 1; k < images.size(); ++k) EXPECT_NEAR(images[k] - images[k - 1], 1.0 / 15, 2e-6);
  // Mid-exposure: the slow scenario exposes 4 ms from each frame start.
  EXPECT_NEAR(images[0] - 1700000000.0, 0.5 * sim::scenarioByName("slow").conditions.exposure_ms * 1e-3, 2e-6);
  EXPECT_NEAR(images[0] - 1700000000.0, 0.002, 2e-6);
  ASSERT_GE(tf.size(), 90u);
  EXPECT_EQ(odom, tf);
  EXPECT_NEAR((tf.back() - tf.front()) / (tf.size() - 1), 1.0 / 30, 1e-6);
  // Ground truth at every image stamp (and at the odometry's).
  const std::set<double> truth_set(truth.begin(), truth.end());
  for (double t : images) EXPECT_EQ(truth_set.count(t), 1u) << "no truth at " << t;
  for (double t : tf) EXPECT_EQ(truth_set.count(t), 1u);
  bag.close();
}

TEST_F(SimBag, CameraInfoIsACalibrationSlightlyOffTheTruth) {
  ASSERT_EQ(exit_a_, 0);
  rosbag::Bag bag(dir_ + "/a.bag");
  rosbag::View view(bag, rosbag::TopicQuery(std::string("/camera/camera_info")));
  const auto info = view.begin()->instantiate<sensor_msgs::CameraInfo>();
  EXPECT_EQ(info->header.frame_id, "down_camera_optical");
  EXPECT_EQ(info->distortion_model, "plumb_bob");
  ASSERT_EQ(info->D.size(), 5u);
  const sim::CameraIntrinsics truth = sim::CameraIntrinsics::referenceDevice(320, 256, 600);
  EXPECT_NEAR(std::abs(info->K[0] / truth.fx - 1), 0.003, 1e-9);
  EXPECT_NEAR(std::abs(info->K[4] / truth.fy - 1), 0.003, 1e-9);
  EXPECT_NEAR(std::hypot(info->K[2] - truth.cx, info->K[5] - truth.cy), 1.5, 1e-9);
  EXPECT_NEAR(std::abs(info->D[0] - truth.distortion[0]), 0.004, 1e-9);
  EXPECT_EQ(info->P[0], info->K[0]);
  bag.close();
}

TEST_F(SimBag, NodeMapAndTruthCsvBesideTheBag) {
  ASSERT_EQ(exit_a_, 0);
  const auto surveyed = ground_node_localization::NodeMap::loadFile(dir_ + "/a_nodes.yaml");
  const sim::Warehouse truth(sim::WarehouseOptions(), ground_node_localization::NodeModel(), 5);
  ASSERT_EQ(surveyed.size(), truth.trueMap().size());
  double worst = 0, sum2 = 0;
  for (const auto& n : truth.trueMap().nodes()) {
    const auto* s = surveyed.find(n.id);
    ASSERT_NE(s, nullptr);
    const double d = std::hypot(s->x - n.x, s->y - n.y);
    worst = std::max(worst, d);
    sum2 += d * d;
  }
  const double rms = std::sqrt(sum2 / truth.trueMap().size());
  EXPECT_GT(rms, 0.002);  // about 2 mm per axis: 2.8 mm radial
  EXPECT_LT(rms, 0.0036);
  EXPECT_LT(worst, 0.015);

  std::ifstream csv(dir_ + "/a_truth.csv");
  std::string line;
  ASSERT_TRUE(std::getline(csv, line));
  EXPECT_EQ(line, "stamp_ns,node_id,rotation,code_px,blur_px");
  rosbag::Bag bag(dir_ + "/a.bag");
  std::set<long long> image_ns;
  for (const rosbag::MessageInstance& m : rosbag::View(bag, rosbag::TopicQuery(std::string("/camera/image_raw"))))
    image_ns.insert(static_cast<long long>(m.getTime().toNSec()));
  int rows = 0;
  while (std::getline(csv, line)) {
    long long stamp, id;
    int rotation;
    double code, blur;
    ASSERT_EQ(std::sscanf(line.c_str(), "%lld,%lld,%d,%lf,%lf", &stamp, &id, &rotation, &code, &blur), 5) << line;
    EXPECT_EQ(image_ns.count(stamp), 1u) << line;
    EXPECT_NE(truth.trueMap().find(id), nullptr) << line;
    EXPECT_GE(rotation, 0);
    EXPECT_LE(rotation, 3);
    EXPECT_GT(code, 2);  // 320 px image, 600 px focal: small codes
    EXPECT_GE(blur, 0);
    ++rows;
  }
  EXPECT_GT(rows, 10);  // the walk starts over a node
  bag.close();
  // The statistics line.
  const std::string out = readFile(dir_ + "/a.out");
  EXPECT_NE(out.find("scenario slow: 45 frames"), std::string::npos) << out;
  EXPECT_NE(out.find("frames/s"), std::string::npos) << out;
}

TEST_F(SimBag, SameSeedSameBytesWhateverTheThreadCount) {
  ASSERT_EQ(exit_a_, 0);
  ASSERT_EQ(exit_b_, 0);
  const std::string a = readFile(dir_ + "/a.bag"), b = readFile(dir_ + "/b.bag");
  ASSERT_GT(a.size(), 45u * 320 * 256);
  EXPECT_TRUE(a == b) << "bags differ";
  EXPECT_EQ(readFile(dir_ + "/a_truth.csv"), readFile(dir_ + "/b_truth.csv"));
  EXPECT_EQ(readFile(dir_ + "/a_nodes.yaml"), readFile(dir_ + "/b_nodes.yaml"));
}

TEST_F(SimBag, BadArgumentsExitNonZeroWithOneLine) {
  for (const std::string& arguments :
       {std::string("--scenario nope --out ") + dir_ + "/x.bag", std::string("--seed x --out ") + dir_ + "/x.bag",
        std::string("--out ") + dir_ + "/x.txt", std::string("--rate 100 --out ") + dir_ + "/x.bag",
        std::string("--bogus 1")}) {
    EXPECT_NE(run(arguments, dir_ + "/bad.out", dir_ + "/bad.err"), 0) << arguments;
    const std::string err = readFile(dir_ + "/bad.err");
    EXPECT_EQ(err.rfind("simulate: ", 0), 0u) << err;
    EXPECT_EQ(std::count(err.begin(), err.end(), '\n'), 1) << err;
  }
  EXPECT_EQ(run("--help", dir_ + "/help.out", dir_ + "/help.err"), 0);
  EXPECT_NE(readFile(dir_ + "/help.out").find("--scenario"), std::string::npos);
}

TEST_F(SimBag, StillsWithCameraYamlNodesAndTruth) {
  const std::string stills = dir_ + "/stills";
  ASSERT_EQ(run("--scenario fast --seed 9 --stills " + stills + " --count 5 --width 320 --height 256 --focal 600 --quiet",
                dir_ + "/s.out", dir_ + "/s.err"),
            0)
      << readFile(dir_ + "/s.err");
  // camera.yaml in the ROS calibration format: the calibration, off the true optics.
  const YAML::Node camera = YAML::LoadFile(stills + "/camera.yaml");
  EXPECT_EQ(camera["image_width"].as<int>(), 320);
  EXPECT_EQ(camera["image_height"].as<int>(), 256);
  EXPECT_EQ(camera["distortion_model"].as<std::string>(), "plumb_bob");
  EXPECT_EQ(camera["camera_matrix"]["data"].size(), 9u);
  EXPECT_EQ(camera["distortion_coefficients"]["data"].size(), 5u);
  EXPECT_EQ(camera["rectification_matrix"]["rows"].as<int>(), 3);
  EXPECT_EQ(camera["projection_matrix"]["data"].size(), 12u);
  EXPECT_FALSE(camera["camera_name"].as<std::string>().empty());
  const double fx = camera["camera_matrix"]["data"][0].as<double>();
  EXPECT_NEAR(std::abs(fx / 600.0 - 1), 0.003, 1e-9);
  const auto nodes = ground_node_localization::NodeMap::loadFile(stills + "/nodes.yaml");
  // truth.json (JSON is YAML): one entry per image, every fifth without a node.
  const YAML::Node truth = YAML::LoadFile(stills + "/truth.json");
  ASSERT_EQ(truth.size(), 5u);
  for (std::size_t i = 0; i < truth.size(); ++i) {
    const YAML::Node& entry = truth[i];
    const cv::Mat image = cv::imread(stills + "/" + entry["image"].as<std::string>(), cv::IMREAD_UNCHANGED);
    ASSERT_FALSE(image.empty());
    EXPECT_EQ(image.type(), CV_8UC1);
    EXPECT_EQ(image.cols, 320);
    EXPECT_TRUE(entry["camera_in_map"]["qw"].IsDefined());
    if (i == 4) {
      EXPECT_TRUE(entry["node_id"].IsNull());
      EXPECT_EQ(entry["nodes_partly_in_view"].as<int>(), 0);
      continue;
    }
    ASSERT_FALSE(entry["node_id"].IsNull()) << "image " << i;
    EXPECT_NE(nodes.find(entry["node_id"].as<long long>()), nullptr);
    const int rotation = entry["rotation"].as<int>();
    EXPECT_GE(rotation, 0);
    EXPECT_LE(rotation, 3);
    EXPECT_GT(entry["code_px"].as<double>(), 1.0);
    EXPECT_GE(entry["blur_px"].as<double>(), 0.0);
    EXPECT_EQ(entry["points"].size(), 9u);
    // The camera is above the floor in both frames, at the same height.
    EXPECT_NEAR(entry["camera_in_node"]["z"].as<double>(), entry["camera_in_map"]["z"].as<double>(), 1e-6);
    EXPECT_GT(entry["camera_in_node"]["z"].as<double>(), 0.5);
  }
}

// --plant-misreads: a real sticker whose codes carry the well-formed id of another node of the
// map. libdmtx reads that other id on a sharp frame; _planted.csv lists it; _truth.csv and the
// node map keep the true id; the same seed gives the same bytes; without the option no csv.
TEST_F(SimBag, PlantedMisreadDecodesAsAnotherNodesIdAndIsListed) {
  ASSERT_EQ(exit_a_, 0);
  std::ifstream none(dir_ + "/a_planted.csv");
  EXPECT_FALSE(none.good()) << "no planted csv without --plant-misreads";
  // 640 x 512 at the reference focal length: the reference device's code sizes, a quarter of its pixels.
  const std::uint64_t seed = 1;
  const double duration = 6, rate = 15;
  const std::string common = "--scenario slow --seed 1 --duration 6 --width 640 --height 512 --focal 2400 --quiet "
                             "--no-decode-stats --plant-misreads 1";
  ASSERT_EQ(run(common + " --out " + dir_ + "/p.bag", dir_ + "/p.out", dir_ + "/p.err"), 0)
      << readFile(dir_ + "/p.err");
  ASSERT_EQ(run(common + " --out " + dir_ + "/q.bag", dir_ + "/q.out", dir_ + "/q.err"), 0);
  EXPECT_TRUE(readFile(dir_ + "/p.bag") == readFile(dir_ + "/q.bag")) << "planted bags differ";
  EXPECT_EQ(readFile(dir_ + "/p_planted.csv"), readFile(dir_ + "/q_planted.csv"));

  long long true_id = -1, shown_id = -1;
  ASSERT_TRUE(readOnePlantedRow(dir_ + "/p_planted.csv", &true_id, &shown_id));
  std::string line;
  // Both are nodes of the (unchanged, true-id) map, at least 5 m apart.
  sim::WarehouseOptions warehouse_options;
  auto warehouse = std::make_shared<sim::Warehouse>(warehouse_options, ground_node_localization::NodeModel(), seed);
  const auto surveyed = ground_node_localization::NodeMap::loadFile(dir_ + "/p_nodes.yaml");
  EXPECT_EQ(surveyed.size(), warehouse->trueMap().size());
  const auto* true_node = warehouse->trueMap().find(true_id);
  const auto* shown_node = warehouse->trueMap().find(shown_id);
  ASSERT_NE(true_node, nullptr);
  ASSERT_NE(shown_node, nullptr);
  EXPECT_NE(surveyed.find(true_id), nullptr);
  EXPECT_GE(std::hypot(true_node->x - shown_node->x, true_node->y - shown_node->y), 5.0);

  // _truth.csv has the true id, seen whole only after the first 3 s; the sharpest such frame.
  std::ifstream csv(dir_ + "/p_truth.csv");
  ASSERT_TRUE(std::getline(csv, line));
  long long sharpest_ns = -1;
  double sharpest_blur = 1e9;
  int rows = 0;
  while (std::getline(csv, line)) {
    long long stamp, id;
    int rotation;
    double code, blur;
    ASSERT_EQ(std::sscanf(line.c_str(), "%lld,%lld,%d,%lf,%lf", &stamp, &id, &rotation, &code, &blur), 5) << line;
    if (id != true_id) continue;
    ++rows;
    EXPECT_GE(stamp - 1700000000LL * 1000000000LL, 3000000000LL) << line;
    if (blur < sharpest_blur) sharpest_blur = blur, sharpest_ns = stamp;
  }
  ASSERT_GT(rows, 0) << "the planted node is never seen whole";
  EXPECT_LT(sharpest_blur, 4.0);  // walking slowly: about 3 px of travel in the 4 ms exposure

  // The sharpest frame, read back from the bag; the node's true view, recomputed from the walk.
  cv::Mat image;
  rosbag::Bag bag(dir_ + "/p.bag");
  for (const rosbag::MessageInstance& m : rosbag::View(bag, rosbag::TopicQuery(std::string("/camera/image_raw")))) {
    if (static_cast<long long>(m.getTime().toNSec()) != sharpest_ns) continue;
    const auto msg = m.instantiate<sensor_msgs::Image>();
    image = cv::Mat(msg->height, msg->width, CV_8UC1, const_cast<std::uint8_t*>(msg->data.data()), msg->step).clone();
  }
  bag.close();
  ASSERT_FALSE(image.empty());
  warehouse->plantMisread(true_id, shown_id);
  const sim::Scenario scenario = sim::scenarioByName("slow");
  sim::WalkOptions walk_options;
  walk_options.duration_s = duration;
  const sim::Walk walk(*warehouse, scenario, walk_options, seed);
  const sim::Renderer renderer(warehouse, sim::CameraIntrinsics::referenceDevice(640, 512, 2400));
  const double exposure_s = scenario.conditions.exposure_ms * 1e-3;
  const double mid = (sharpest_ns - 1700000000LL * 1000000000LL) * 1e-9;
  const long long frame = std::llround((mid - 0.5 * exposure_s) * rate);
  const double start = frame / rate;
  const sim::ExposurePath path = [&](double f) { return walk.cameraInMap(start + f * exposure_s); };
  const sim::NodeInView* view = nullptr;
  const std::vector<sim::NodeInView> in_view = renderer.nodesInView(path);
  for (const sim::NodeInView& n : in_view)
    if (n.id == true_id) view = &n;
  ASSERT_NE(view, nullptr);
  EXPECT_TRUE(view->whole);
  EXPECT_EQ(view->shown_id, shown_id);

  // libdmtx on the sticker's region (as the statistics pass does): the shown id, never the true one.
  const auto model = warehouse->model();
  double u0 = 1e30, v0 = 1e30, u1 = -1e30, v1 = -1e30;
  for (const cv::Vec2d& c : view->sticker_corners)
    u0 = std::min(u0, c[0]), v0 = std::min(v0, c[1]), u1 = std::max(u1, c[0]), v1 = std::max(v1, c[1]);
  const double margin = 0.15 * std::max(u1 - u0, v1 - v0) + 4;
  const cv::Rect roi = cv::Rect(cv::Point(static_cast<int>(u0 - margin), static_cast<int>(v0 - margin)),
                                cv::Point(static_cast<int>(u1 + margin), static_cast<int>(v1 + margin))) &
                       cv::Rect(0, 0, image.cols, image.rows);
  cv::Mat region = image(roi).clone();
  cv::resize(region, region, cv::Size(), 2.0, 2.0, cv::INTER_CUBIC);
  const std::string shown_prefix = model.payload(shown_id, 1).substr(0, model.id_digits);
  const std::string true_prefix = model.payload(true_id, 1).substr(0, model.id_digits);
  int shown_reads = 0;
  for (const std::string& payload : sim::decodeDataMatrix(region, 2000, 8)) {
    if (payload.size() != static_cast<std::size_t>(model.id_digits + 1)) continue;  // a garbled read
    EXPECT_NE(payload.substr(0, model.id_digits), true_prefix) << payload;
    if (payload.substr(0, model.id_digits) == shown_prefix) {
      ++shown_reads;
      EXPECT_GE(payload.back(), '1');
      EXPECT_LE(payload.back(), '8');
    }
  }
  EXPECT_GE(shown_reads, 1) << "libdmtx reads no code of the planted node at blur " << sharpest_blur << " px";
  // The statistics' decoder calls it what it is: a well-formed payload of another node.
  const sim::DecodeOutcome outcome = sim::decodeNodeRegion(image, *view, model, 1000);
  EXPECT_TRUE(outcome.misread);
  EXPECT_FALSE(outcome.decoded);
}

// --plant-start (the fault-injection walk planted_start, test/faults/): the node the walk starts
// over is listed in _planted.csv with the id of a node at least 5 m away, the stdout line says so;
// --plant-offset needs --plant-misreads, DX,DY and a bag; bad values exit with one line.
TEST_F(SimBag, PlantStartListsTheStartNodeAndPlantOffsetChecksItsArguments) {
  const std::uint64_t seed = 1;
  const std::string common = "--scenario slow --seed 1 --duration 2 --width 640 --height 512 --focal 2400 --quiet "
                             "--no-decode-stats";
  ASSERT_EQ(run(common + " --plant-start --out " + dir_ + "/s.bag", dir_ + "/s.out", dir_ + "/s.err"), 0)
      << readFile(dir_ + "/s.err");
  long long true_id = -1, shown_id = -1;
  ASSERT_TRUE(readOnePlantedRow(dir_ + "/s_planted.csv", &true_id, &shown_id));
  EXPECT_NE(readFile(dir_ + "/s.out").find("planted start: node " + std::to_string(true_id) + " shows id " +
                                           std::to_string(shown_id)),
            std::string::npos);
  auto warehouse = std::make_shared<sim::Warehouse>(sim::WarehouseOptions(), ground_node_localization::NodeModel(), seed);
  sim::WalkOptions walk_options;
  walk_options.duration_s = 2;
  const sim::Walk walk(*warehouse, sim::scenarioByName("slow"), walk_options, seed);
  EXPECT_EQ(true_id, walk.startNodeId());
  const auto* true_node = warehouse->trueMap().find(true_id);
  const auto* shown_node = warehouse->trueMap().find(shown_id);
  ASSERT_NE(true_node, nullptr);
  ASSERT_NE(shown_node, nullptr);
  EXPECT_GE(std::hypot(true_node->x - shown_node->x, true_node->y - shown_node->y), 5.0);

  for (const std::string& arguments :
       {"--plant-offset 2.4,0 --out " + dir_ + "/x.bag", "--plant-misreads 1 --plant-offset 2.4 --out " + dir_ + "/x.bag",
        "--plant-misreads 1 --plant-offset 0.1,0 --out " + dir_ + "/x.bag",
        "--plant-misreads 1 --plant-offset 2.4,y --out " + dir_ + "/x.bag",
        "--plant-start --stills " + dir_ + "/x --count 2"}) {
    EXPECT_EQ(run(arguments, dir_ + "/bad.out", dir_ + "/bad.err"), 2) << arguments;
    const std::string err = readFile(dir_ + "/bad.err");
    EXPECT_EQ(err.rfind("simulate: ", 0), 0u) << err;
    EXPECT_EQ(std::count(err.begin(), err.end(), '\n'), 1) << err;
  }
}
