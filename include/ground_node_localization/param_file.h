// A site's parameter file (localization.launch params:=FILE, localize_bag --params FILE) checked
// against what the pipeline reads, before anything loads it: an unknown key, a key of a nodelet
// that does not exist, a value of the wrong type or a key that a launch argument sets are each an
// error naming the file and line. Without this check roslaunch loads such keys silently and the
// nodelet runs on its default: a typo in a threshold would never show.
#pragma once

#include <map>
#include <string>
#include <vector>

namespace ground_node_localization {

/// The type of a parameter as the parameter server would hold it from the YAML (the rosparam
/// loader's rules): an int is also accepted where a double is expected, as roscpp does.
enum class ParamType { kBool, kInt, kDouble, kString };

struct ParamSection {
  std::map<std::string, ParamType> params;         ///< key -> type (the .cfg parameters)
  std::map<std::string, std::string> launch_args;  ///< key -> the launch argument that sets it (not the file)
};

/// Section (nodelet name, the file's top-level key) -> what it may hold.
using ParamSchema = std::map<std::string, ParamSection>;

/// Every problem of the file at path against schema, each "FILE:LINE: reason"; empty when the file
/// validates. An empty file, or one holding only `{}`, validates. Only the sections named in
/// check_sections have their keys checked (all of them when it is empty); every top-level key must
/// be a section of the schema.
std::vector<std::string> checkParamFile(const std::string& path, const ParamSchema& schema,
                                        const std::vector<std::string>& check_sections = {});

/// The closest known name to an unknown one (edit distance at most 3), or "" (for "did you mean").
std::string closestName(const std::string& unknown, const std::vector<std::string>& known);

}  // namespace ground_node_localization
