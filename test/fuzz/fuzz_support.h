// Shared by the libFuzzer harnesses (test/fuzz/fuzz_*.cpp, built by test/fuzz/CMakeLists.txt with
// clang) and by their regression gtest (test_fuzz_regressions.cpp, built with gcc in the main
// tree): a byte reader, the check macro and the harness entry points.
//
// Each harness is one function `int fuzzX(const uint8_t*, size_t)`. Its file defines the libFuzzer
// entry point unless GNL_FUZZ_NO_MAIN is set, so that the gtest replays a file through exactly
// the code the fuzzer ran. A harness reports a bug by GNL_FUZZ_CHECK (an invariant broken) or by
// letting an exception escape that the API does not document; sanitizer findings abort by
// themselves under the fuzzer.
#pragma once

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <stdexcept>
#include <string>

namespace gnl_fuzz {

/// Thrown by GNL_FUZZ_CHECK in the regression gtest (GNL_FUZZ_NO_MAIN), which reports it; under
/// the fuzzer a broken check aborts, which libFuzzer records as a crash with its input.
struct CheckFailure : std::logic_error {
  using std::logic_error::logic_error;
};

[[noreturn]] inline void checkFailed(const char* condition, const char* file, int line, const std::string& detail) {
  const std::string message = std::string(file) + ":" + std::to_string(line) + ": check failed: " + condition +
                              (detail.empty() ? "" : " (" + detail + ")");
#ifdef GNL_FUZZ_NO_MAIN
  throw CheckFailure(message);
#else
  std::cerr << message << std::endl;
  std::abort();
#endif
}

#define GNL_FUZZ_CHECK(condition, detail) \
  do {                                     \
    if (!(condition)) ::gnl_fuzz::checkFailed(#condition, __FILE__, __LINE__, (detail)); \
  } while (0)

/// Reads fixed-size little-endian fields from the fuzz input; past its end every read gives zeros,
/// so that any input is a valid description (libFuzzer's mutations stay meaningful).
class ByteReader {
 public:
  ByteReader(const uint8_t* data, std::size_t size) : data_(data), size_(size) {}

  uint8_t u8() { return pos_ < size_ ? data_[pos_++] : 0; }
  uint16_t u16() { return static_cast<uint16_t>(u8() | (u8() << 8)); }
  uint32_t u32() { return static_cast<uint32_t>(u16()) | (static_cast<uint32_t>(u16()) << 16); }
  double f64() {
    uint64_t bits = static_cast<uint64_t>(u32()) | (static_cast<uint64_t>(u32()) << 32);
    double value;
    std::memcpy(&value, &bits, sizeof(value));
    return value;
  }
  std::size_t remaining() const { return size_ - pos_; }
  const uint8_t* rest() const { return data_ + pos_; }
  /// Up to `n` bytes as a string (fewer at the end of the input).
  std::string text(std::size_t n) {
    n = std::min(n, remaining());
    std::string out(reinterpret_cast<const char*>(data_ + pos_), n);
    pos_ += n;
    return out;
  }

 private:
  const uint8_t* data_;
  std::size_t size_;
  std::size_t pos_ = 0;
};

int fuzzNodeMap(const uint8_t* data, std::size_t size);
int fuzzCameraYaml(const uint8_t* data, std::size_t size);
int fuzzPayload(const uint8_t* data, std::size_t size);
int fuzzRosImage(const uint8_t* data, std::size_t size);
int fuzzPipeline(const uint8_t* data, std::size_t size);

}  // namespace gnl_fuzz

#ifdef GNL_FUZZ_NO_MAIN
#define GNL_FUZZ_ENTRY(function)
#else
#define GNL_FUZZ_ENTRY(function)                                                  \
  extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, std::size_t size) { \
    return ::gnl_fuzz::function(data, size);                                      \
  }
#endif
