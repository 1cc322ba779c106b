#include "ground_node_localization/param_file.h"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <regex>

#include "yaml_location.h"

namespace ground_node_localization {

namespace {

const char* typeName(ParamType type) {
  switch (type) {
    case ParamType::kBool: return "a bool (true or false)";
    case ParamType::kInt: return "an integer";
    case ParamType::kDouble: return "a number";
    case ParamType::kString: return "a string";
  }
  return "?";
}

enum class Resolved { kNull, kBool, kInt, kDouble, kString, kOther };

// How roslaunch's rosparam loader (PyYAML, YAML 1.1) types a plain scalar: "1e-3" has no dot and is
// a string there, "yes" is a bool. The parameter server then holds that type.
Resolved resolve(const YAML::Node& node) {
  if (!node.IsScalar()) return node.IsNull() ? Resolved::kNull : Resolved::kOther;
  if (node.Tag() == "!") return Resolved::kString;  // quoted
  static const std::regex null_re("~|null|Null|NULL|");
  static const std::regex bool_re("yes|Yes|YES|no|No|NO|true|True|TRUE|false|False|FALSE|on|On|ON|off|Off|OFF");
  static const std::regex int_re("[-+]?(0b[0-1_]+|0[0-7_]+|(0|[1-9][0-9_]*)|0x[0-9a-fA-F_]+)");
  static const std::regex float_re(
      "[-+]?([0-9][0-9_]*)?\\.[0-9.]*([eE][-+][0-9]+)?|[-+]?\\.(inf|Inf|INF)|\\.(nan|NaN|NAN)");
  const std::string& s = node.Scalar();
  if (std::regex_match(s, null_re)) return Resolved::kNull;
  if (std::regex_match(s, bool_re)) return Resolved::kBool;
  if (std::regex_match(s, int_re)) return Resolved::kInt;
  if (std::regex_match(s, float_re)) return Resolved::kDouble;
  return Resolved::kString;
}

bool looksNumeric(const std::string& s) {
  static const std::regex number_re("[-+]?([0-9]+\\.?[0-9]*|\\.[0-9]+)([eE][-+]?[0-9]+)?");
  return std::regex_match(s, number_re);
}

std::string typeError(const std::string& section, const std::string& key, ParamType expected,
                      const YAML::Node& value) {
  const Resolved got = resolve(value);
  const bool ok = (expected == ParamType::kBool && got == Resolved::kBool) ||
                  (expected == ParamType::kInt && got == Resolved::kInt) ||
                  (expected == ParamType::kDouble && (got == Resolved::kInt || got == Resolved::kDouble)) ||
                  (expected == ParamType::kString && got == Resolved::kString);
  if (ok) return "";
  std::string reason = section + "/" + key + " must be " + typeName(expected);
  if (got == Resolved::kNull) return reason + ", it has no value";
  if (got == Resolved::kOther) return reason + ", not a " + (value.IsMap() ? "map" : "list");
  reason += ", not '" + value.Scalar() + "'";
  if (expected == ParamType::kDouble && got == Resolved::kString && looksNumeric(value.Scalar()))
    reason += " (rosparam reads an exponent without a decimal point as a string: write it as 1.0e-3)";
  else if (expected == ParamType::kInt && got == Resolved::kDouble)
    reason += " (write a whole number without a decimal point)";
  return reason;
}

std::vector<std::string> namesOf(const ParamSchema& schema) {
  std::vector<std::string> names;
  for (const auto& kv : schema) names.push_back(kv.first);
  return names;
}

std::string joined(const std::vector<std::string>& names) {
  std::string out;
  for (const std::string& n : names) out += (out.empty() ? "" : ", ") + n;
  return out;
}

}  // namespace

std::string closestName(const std::string& unknown, const std::vector<std::string>& known) {
  std::string best;
  std::size_t best_distance = 4;  // more than 3 edits: no suggestion
  for (const std::string& name : known) {
    // Levenshtein distance, one row at a time.
    std::vector<std::size_t> row(name.size() + 1);
    for (std::size_t j = 0; j <= name.size(); ++j) row[j] = j;
    for (std::size_t i = 1; i <= unknown.size(); ++i) {
      std::size_t diagonal = row[0];
      row[0] = i;
      for (std::size_t j = 1; j <= name.size(); ++j) {
        const std::size_t above = row[j];
        row[j] = std::min({row[j] + 1, row[j - 1] + 1, diagonal + (unknown[i - 1] == name[j - 1] ? 0 : 1)});
        diagonal = above;
      }
    }
    if (row[name.size()] < best_distance) best_distance = row[name.size()], best = name;
  }
  return best;
}

std::vector<std::string> checkParamFile(const std::string& path, const ParamSchema& schema,
                                        const std::vector<std::string>& check_sections) {
  std::vector<std::string> errors;
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::BadFile&) {
    return {path + ": cannot read the parameter file"};
  } catch (const YAML::ParserException& e) {
    return {formatError(path, e.mark.line + 1, "does not parse as YAML: " + e.msg)};
  } catch (const YAML::Exception& e) {
    return {path + ": does not parse as YAML: " + e.what()};
  }
  if (root.IsNull()) return errors;
  if (!root.IsMap())
    return {formatError(path, lineOf(root), "the top level must be a map keyed by nodelet name (" + joined(namesOf(schema)) + ")")};
  for (const auto& section_kv : root) {
    const std::string section = section_kv.first.Scalar();
    const auto known = schema.find(section);
    if (known == schema.end()) {
      std::string reason = "unknown nodelet '" + section + "' (the file's top-level keys are " + joined(namesOf(schema)) + ")";
      const std::string guess = closestName(section, namesOf(schema));
      if (!guess.empty()) reason += "; did you mean '" + guess + "'?";
      errors.push_back(formatError(path, lineOf(section_kv.first), reason));
      continue;
    }
    if (!check_sections.empty() &&
        std::find(check_sections.begin(), check_sections.end(), section) == check_sections.end())
      continue;
    const YAML::Node& params = section_kv.second;
    if (params.IsNull()) continue;
    if (!params.IsMap()) {
      errors.push_back(formatError(path, lineOf(params), section + " must be a map of parameter: value"));
      continue;
    }
    std::vector<std::string> names;
    for (const auto& p : known->second.params) names.push_back(p.first);
    for (const auto& p : params) {
      const std::string key = p.first.Scalar();
      const auto type = known->second.params.find(key);
      if (type != known->second.params.end()) {
        const std::string error = typeError(section, key, type->second, p.second);
        if (!error.empty()) errors.push_back(formatError(path, lineOf(p.second), error));
        continue;
      }
      const auto launch_arg = known->second.launch_args.find(key);
      if (launch_arg != known->second.launch_args.end()) {
        errors.push_back(formatError(path, lineOf(p.first),
                            section + "/" + key + " is set by the launch argument " + launch_arg->second +
                                ", which overrides this file: give it there"));
        continue;
      }
      std::string reason = "unknown parameter '" + key + "' of " + section;
      const std::string guess = closestName(key, names);
      if (!guess.empty()) reason += "; did you mean '" + guess + "'?";
      reason += " (the parameters are in config/default_params.yaml)";
      errors.push_back(formatError(path, lineOf(p.first), reason));
    }
  }
  return errors;
}

}  // namespace ground_node_localization
