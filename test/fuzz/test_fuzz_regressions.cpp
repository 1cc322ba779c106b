// Replays every input the fuzzers crashed on (test/fuzz/regressions/<harness>/) and the seed corpus
// (test/fuzz/corpus/<harness>/) through the harness functions themselves (test/fuzz/fuzz_*.cpp,
// built here with GNL_FUZZ_NO_MAIN and gcc), so that a fixed crash stays fixed without clang.
// A harness check that fails, or an exception escaping a harness, fails the test with the file.
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <vector>

#include "fuzz_support.h"

namespace fs = std::filesystem;

namespace {

using Harness = int (*)(const uint8_t*, std::size_t);

struct Case {
  const char* name;
  Harness harness;
};

const Case kHarnesses[] = {{"fuzz_node_map", gnl_fuzz::fuzzNodeMap},
                           {"fuzz_camera_yaml", gnl_fuzz::fuzzCameraYaml},
                           {"fuzz_payload", gnl_fuzz::fuzzPayload},
                           {"fuzz_ros_image", gnl_fuzz::fuzzRosImage},
                           {"fuzz_pipeline", gnl_fuzz::fuzzPipeline}};

std::vector<fs::path> filesIn(const fs::path& directory) {
  std::vector<fs::path> files;
  if (!fs::is_directory(directory)) return files;
  for (const auto& entry : fs::directory_iterator(directory))
    if (entry.is_regular_file() && entry.path().filename().string().rfind('.', 0) != 0) files.push_back(entry.path());
  std::sort(files.begin(), files.end());
  return files;
}

// Runs every file of `kind` (regressions or corpus) of one harness; returns how many ran.
int replay(const Case& c, const std::string& kind) {
  int count = 0;
  for (const fs::path& path : filesIn(fs::path(GNL_FUZZ_DATA_DIR) / kind / c.name)) {
    std::ifstream in(path, std::ios::binary);
    const std::vector<uint8_t> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    SCOPED_TRACE(path.string());
    try {
      c.harness(bytes.data(), bytes.size());
    } catch (const gnl_fuzz::CheckFailure& e) {
      ADD_FAILURE() << path << ": " << e.what();
    } catch (const std::exception& e) {
      ADD_FAILURE() << path << ": exception escaped the harness: " << e.what();
    }
    ++count;
  }
  return count;
}

class FuzzRegressions : public testing::TestWithParam<Case> {};

}  // namespace

TEST_P(FuzzRegressions, CrashInputsNoLongerCrash) {
  const int n = replay(GetParam(), "regressions");
  std::cout << GetParam().name << ": " << n << " regression input(s)" << std::endl;
}

TEST_P(FuzzRegressions, SeedCorpusRuns) {
  const int n = replay(GetParam(), "corpus");
  EXPECT_GT(n, 0) << "no seed corpus for " << GetParam().name << " in " << GNL_FUZZ_DATA_DIR;
}

// Also without any input: the harnesses take empty and one-byte inputs (libFuzzer starts with them).
TEST_P(FuzzRegressions, EmptyAndTinyInputs) {
  const uint8_t bytes[2] = {0xff, 0x00};
  EXPECT_NO_THROW(GetParam().harness(bytes, 0));
  EXPECT_NO_THROW(GetParam().harness(bytes, 1));
  EXPECT_NO_THROW(GetParam().harness(bytes + 1, 1));
}

INSTANTIATE_TEST_SUITE_P(Harnesses, FuzzRegressions, testing::ValuesIn(kHarnesses),
                         [](const testing::TestParamInfo<Case>& info) { return std::string(info.param.name); });
