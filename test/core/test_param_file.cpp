// The site parameter file check: every problem named with the file and line, before roslaunch's
// rosparam would load a typo silently.
#include "ground_node_localization/param_file.h"

#include <gtest/gtest.h>

#include <cstdio>
#include <fstream>
#include <string>

using namespace ground_node_localization;

namespace {

ParamSchema schema() {
  ParamSchema s;
  s["node_detector"].params = {{"decimation", ParamType::kInt},
                               {"match_ratio", ParamType::kDouble},
                               {"tracking_enabled", ParamType::kBool},
                               {"reference_image", ParamType::kString}};
  s["node_detector"].launch_args = {{"node_map", "node_map:="}};
  s["pose_estimator"].params = {{"max_position_sigma", ParamType::kDouble}};
  s["pose_estimator"].launch_args = {{"tf_rate", "tf_rate:="}};
  return s;
}

std::string write(const std::string& text) {
  char name[] = "/tmp/test_param_file_XXXXXX.yaml";
  const int fd = mkstemps(name, 5);
  EXPECT_GE(fd, 0);
  close(fd);
  std::ofstream(name) << text;
  return name;
}

std::vector<std::string> check(const std::string& text, const std::vector<std::string>& sections = {}) {
  const std::string path = write(text);
  std::vector<std::string> errors = checkParamFile(path, schema(), sections);
  for (std::string& e : errors) {
    EXPECT_EQ(e.rfind(path + ":", 0), 0u) << "every error starts with the file: " << e;
    e = e.substr(path.size());
  }
  std::remove(path.c_str());
  return errors;
}

}  // namespace

TEST(ParamFile, AFileOfKnownKeysAndRightTypesValidates) {
  EXPECT_TRUE(check("node_detector:\n  decimation: 2\n  match_ratio: 1  # an int is a number\n"
                    "  tracking_enabled: false\n  reference_image: /tmp/node.png\n"
                    "pose_estimator:\n  max_position_sigma: 0.5\n")
                  .empty());
  EXPECT_TRUE(check("").empty());
  EXPECT_TRUE(check("{}\n").empty());
  EXPECT_TRUE(check("node_detector:\n").empty());
}

TEST(ParamFile, AnUnknownKeyIsNamedWithItsLineAndTheClosestName) {
  const auto errors = check("node_detector:\n  decimation: 2\n  decimaton: 3\n");
  ASSERT_EQ(errors.size(), 1u);
  EXPECT_EQ(errors[0].rfind(":3: unknown parameter 'decimaton' of node_detector; did you mean 'decimation'?", 0), 0u)
      << errors[0];
}

TEST(ParamFile, AnUnknownNodeletIsNamed) {
  const auto errors = check("node_detectr:\n  decimation: 2\n");
  ASSERT_EQ(errors.size(), 1u);
  EXPECT_NE(errors[0].find(":1: unknown nodelet 'node_detectr'"), std::string::npos) << errors[0];
  EXPECT_NE(errors[0].find("did you mean 'node_detector'?"), std::string::npos) << errors[0];
}

TEST(ParamFile, WrongTypesAreNamedAsRosparamWouldReadThem) {
  const auto errors = check(
      "node_detector:\n"
      "  decimation: two\n"          // 2: a string
      "  match_ratio: 1e-3\n"        // 3: PyYAML (YAML 1.1) reads this as a string
      "  tracking_enabled: 1\n"      // 4: an int, not a bool
      "  reference_image: 5\n"       // 5: an int, not a string
      "pose_estimator:\n"
      "  max_position_sigma: [1, 2]\n");  // 7: a list
  ASSERT_EQ(errors.size(), 5u);
  EXPECT_EQ(errors[0].rfind(":2: node_detector/decimation must be an integer, not 'two'", 0), 0u) << errors[0];
  EXPECT_EQ(errors[1].rfind(":3: node_detector/match_ratio must be a number, not '1e-3' (rosparam", 0), 0u)
      << errors[1];
  EXPECT_EQ(errors[2].rfind(":4: node_detector/tracking_enabled must be a bool", 0), 0u) << errors[2];
  EXPECT_EQ(errors[3].rfind(":5: node_detector/reference_image must be a string", 0), 0u) << errors[3];
  EXPECT_EQ(errors[4].rfind(":7: pose_estimator/max_position_sigma must be a number, not a list", 0), 0u)
      << errors[4];
  EXPECT_TRUE(check("node_detector:\n  match_ratio: 1.0e-3\n  tracking_enabled: yes\n").empty());
  const auto decimal = check("node_detector:\n  decimation: 2.0\n");
  ASSERT_EQ(decimal.size(), 1u);
  EXPECT_NE(decimal[0].find("without a decimal point"), std::string::npos) << decimal[0];
  const auto quoted = check("node_detector:\n  decimation: \"2\"\n");
  ASSERT_EQ(quoted.size(), 1u) << "a quoted number is a string on the parameter server";
}

TEST(ParamFile, AKeyALaunchArgumentSetsIsAnError) {
  const auto errors = check("pose_estimator:\n  tf_rate: 20.0\n");
  ASSERT_EQ(errors.size(), 1u);
  EXPECT_NE(errors[0].find(":2: pose_estimator/tf_rate is set by the launch argument tf_rate:="), std::string::npos)
      << errors[0];
}

TEST(ParamFile, OnlyTheSectionsAskedForHaveTheirKeysChecked) {
  const std::string text = "node_detector:\n  bogus: 1\npose_estimator:\n  also_bogus: 2\nnot_a_nodelet: 3\n";
  const auto detector = check(text, {"node_detector"});
  ASSERT_EQ(detector.size(), 2u);  // its own key and the unknown top-level key
  EXPECT_NE(detector[0].find(":2: unknown parameter 'bogus'"), std::string::npos) << detector[0];
  EXPECT_NE(detector[1].find(":5: unknown nodelet 'not_a_nodelet'"), std::string::npos) << detector[1];
  EXPECT_EQ(check(text).size(), 3u);
}

TEST(ParamFile, MalformedFilesAreNamedWithTheirLine) {
  const auto errors = check("node_detector:\n  decimation: 2\n   match_ratio: [0.5\n");
  ASSERT_EQ(errors.size(), 1u);
  EXPECT_NE(errors[0].find("does not parse as YAML"), std::string::npos) << errors[0];
  EXPECT_EQ(errors[0].rfind(":3:", 0), 0u) << errors[0];
  const auto list = check("- decimation: 2\n");
  ASSERT_EQ(list.size(), 1u);
  EXPECT_NE(list[0].find("the top level must be a map keyed by nodelet name"), std::string::npos) << list[0];
  const auto scalar_section = check("node_detector: 3\n");
  ASSERT_EQ(scalar_section.size(), 1u);
  EXPECT_NE(scalar_section[0].find("node_detector must be a map"), std::string::npos) << scalar_section[0];
  EXPECT_FALSE(checkParamFile("/nonexistent/params.yaml", schema()).empty());
}

TEST(ParamFile, ClosestNameSuggestsOnlyNearNames) {
  EXPECT_EQ(closestName("decimaton", {"decimation", "orb_levels"}), "decimation");
  EXPECT_EQ(closestName("zzzzzzzz", {"decimation", "orb_levels"}), "");
}
