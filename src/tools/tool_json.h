// JSON of the tools (nlohmann-json): the key order written.
#pragma once

#include <nlohmann/json.hpp>

namespace ground_node_localization {

// ordered_json (keys in the order written) came with nlohmann-json 3.9; before it (3.7 on Noetic's
// Ubuntu 20.04) the keys come out sorted, with the same content.
#if NLOHMANN_JSON_VERSION_MAJOR > 3 || (NLOHMANN_JSON_VERSION_MAJOR == 3 && NLOHMANN_JSON_VERSION_MINOR >= 9)
using OrderedJson = nlohmann::ordered_json;
#else
using OrderedJson = nlohmann::json;
#endif

}  // namespace ground_node_localization
