// fuzz_payload: payload validation (CodeReader::checkPayload, resolveAgreement) on arbitrary
// bytes, as a misreading decoder or a foreign code could produce them, under any node model
// (also one that would not validate: checkPayload is static and public). It must never throw
// or read out of range, and what it accepts must be exactly a payload the model writes.
#include <vector>

#include "fuzz_support.h"
#include "ground_node_localization/code_reader.h"
#include "ground_node_localization/node_map.h"

namespace gnl_fuzz {

using namespace ground_node_localization;

namespace {

const NodeMap& payloadMap() {
  static const NodeMap map("map", 0.0, NodeModel(), {{0, 0, 0, 0}, {42, 1, 0, 0}, {12345, 2, 0, 0}, {99999, 3, 0, 0}});
  return map;
}

}  // namespace

int fuzzPayload(const uint8_t* data, std::size_t size) {
  ByteReader in(data, size);
  const uint8_t flags = in.u8();
  NodeModel model;
  // Bit 0: a model of any id_digits (also 0, negative or huge); else the spec's model.
  if (flags & 1) model.id_digits = static_cast<int8_t>(in.u8());
  const bool with_map = (flags & 2) && model.id_digits == payloadMap().model().id_digits;
  const NodeMap* map = with_map ? &payloadMap() : nullptr;
  // The rest: payloads separated by '\n' (a frame's codes).
  const std::string rest = in.text(in.remaining());
  std::vector<DecodedCode> codes;
  std::size_t start = 0;
  while (start <= rest.size() && codes.size() < 16) {
    std::size_t end = rest.find('\n', start);
    if (end == std::string::npos) end = rest.size();
    DecodedCode code;
    code.payload = rest.substr(start, end - start);
    code.refusal = CodeReader::checkPayload(code.payload, model, map, &code.node_id, &code.cell);
    code.accepted = code.refusal.empty();
    const std::string& r = code.refusal;
    GNL_FUZZ_CHECK(r.empty() || r == "format" || r == "cell_index" || r == "unknown_id", r);
    if (r == "format") {
      GNL_FUZZ_CHECK(code.node_id == -1 && code.cell == -1, code.payload);
    } else {
      GNL_FUZZ_CHECK(code.node_id >= 0 && code.node_id <= model.maxId(), code.payload);
      GNL_FUZZ_CHECK(code.cell >= 0 && code.cell <= 9, code.payload);
    }
    if (code.accepted) {
      GNL_FUZZ_CHECK(code.cell >= 1 && code.cell <= 8, code.payload);
      GNL_FUZZ_CHECK(model.payload(code.node_id, code.cell) == code.payload, code.payload);
      if (map) GNL_FUZZ_CHECK(map->find(code.node_id) != nullptr, code.payload);
    }
    codes.push_back(code);
    start = end + 1;
  }
  const long long agreed = CodeReader::resolveAgreement(&codes);
  if (agreed >= 0) {
    bool named = false;
    for (const DecodedCode& c : codes) named = named || (c.accepted && c.node_id == agreed);
    GNL_FUZZ_CHECK(named, "the agreed id is one an accepted code names");
    for (const DecodedCode& c : codes) GNL_FUZZ_CHECK(!c.accepted || c.node_id == agreed, c.payload);
  }
  return 0;
}

}  // namespace gnl_fuzz

GNL_FUZZ_ENTRY(fuzzPayload)
