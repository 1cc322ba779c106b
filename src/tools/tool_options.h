// Command-line parsing shared by the C++ tools: boost::program_options, with range-checked numbers and
// one-line refusals. Every tool has --help; a bad argument ends with "TOOL: reason (see --help)" and
// exit status 2 (interface.md, "Command-line tools").
#pragma once

#include <boost/program_options.hpp>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <sstream>
#include <string>
#include <vector>

namespace ground_node_localization {
namespace tool_options {

namespace po = boost::program_options;

inline std::string formatNumber(double v) {
  std::ostringstream out;
  if (std::isfinite(v) && v == std::floor(v) && std::fabs(v) < 9e18) out << static_cast<long long>(v);
  else out << v;
  return out.str();
}

/// A number option accepted only in [lo, hi] (NaN never is). Non-numbers are refused by the parser
/// ("the argument ('x') for option '--frames' is invalid"). `whole`: doubles must be whole numbers too.
template <class T>
po::typed_value<T>* ranged(T* target, T lo, T hi, const char* name, bool whole = false) {
  return po::value<T>(target)->notifier([lo, hi, name, whole](const T& v) {
    const double d = static_cast<double>(v);
    if (!(d >= static_cast<double>(lo) && d <= static_cast<double>(hi)))
      throw po::error(std::string("--") + name + " must be in [" + formatNumber(static_cast<double>(lo)) + ", " +
                      formatNumber(static_cast<double>(hi)) + "], not " + formatNumber(d));
    if (whole && d != std::floor(d))
      throw po::error(std::string("--") + name + " must be a whole number, not " + formatNumber(d));
  });
}

/// Integers are read as long long and range-checked: lexical_cast would wrap "-1" into an unsigned type.
inline po::typed_value<long long>* rangedInteger(long long* target, long long lo, long long hi, const char* name) {
  return ranged<long long>(target, lo, hi, name);
}

struct Parsed {
  po::variables_map values;
  std::vector<std::string> ros_arguments;  // name:=value and __name:=value, for ros::init
};

/// Parses argv against `visible` (shown by --help, which is added here), `hidden` (e.g. the positional
/// inputs) and `positional`. --help prints `usage`, the options and `epilog`, then exits 0; any error
/// prints one line on stderr and exits 2. With `ros_arguments`, ROS remapping arguments (a:=b,
/// __name:=x) are set aside instead of refused.
inline Parsed parseOrExit(const char* tool, int argc, char** argv, po::options_description visible,
                          const po::options_description& hidden, const po::positional_options_description& positional,
                          const std::string& usage, const std::string& epilog = "", bool ros_arguments = false) {
  Parsed parsed;
  visible.add_options()("help,h", "this text");
  po::options_description all;
  all.add(visible).add(hidden);
  std::vector<std::string> args;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (ros_arguments && (a.find(":=") != std::string::npos || a.rfind("__", 0) == 0))
      parsed.ros_arguments.push_back(a);
    else
      args.push_back(a);
  }
  try {
    po::store(po::command_line_parser(args).options(all).positional(positional).run(), parsed.values);
    if (parsed.values.count("help")) {
      std::cout << usage << "\n" << visible << epilog;
      std::exit(0);
    }
    po::notify(parsed.values);
  } catch (const po::too_many_positional_options_error&) {
    std::fprintf(stderr, "%s: too many arguments (see --help)\n", tool);
    std::exit(2);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "%s: %s (see --help)\n", tool, e.what());
    std::exit(2);
  }
  return parsed;
}

/// Without positional arguments.
inline Parsed parseOrExit(const char* tool, int argc, char** argv, const po::options_description& visible,
                          const std::string& usage, const std::string& epilog = "", bool ros_arguments = false) {
  return parseOrExit(tool, argc, argv, visible, po::options_description(), po::positional_options_description(),
                     usage, epilog, ros_arguments);
}

[[noreturn]] inline void refuse(const char* tool, const std::string& reason) {
  std::fprintf(stderr, "%s: %s (see --help)\n", tool, reason.c_str());
  std::exit(2);
}

}  // namespace tool_options
}  // namespace ground_node_localization
