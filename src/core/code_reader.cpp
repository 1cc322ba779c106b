#include "ground_node_localization/code_reader.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <sstream>
#include <stdexcept>

#include <dmtx.h>
#include <opencv2/imgproc.hpp>

#include "ground_node_localization/zxing_decoder.h"

namespace ground_node_localization {

DecoderBackend defaultDecoderBackend() {
  return zxingAvailable() ? DecoderBackend::kZxing : DecoderBackend::kLibdmtx;
}

const char* decoderBackendName(DecoderBackend backend) {
  switch (backend) {
    case DecoderBackend::kLibdmtx: return "libdmtx";
    case DecoderBackend::kZxing: return "zxing";
  }
  return "unknown";
}

std::vector<RawCode> DmtxCodeDecoder::decode(const cv::Mat& image_mono8, const DecodeRequest& request,
                                             bool* timed_out) {
  std::vector<RawCode> codes;
  if (timed_out) *timed_out = false;
  if (image_mono8.empty() || image_mono8.type() != CV_8UC1) return codes;
  // The budget is measured from here; DmtxTime has millisecond resolution, so round down (but at
  // least 1 ms) to never overrun by the rounding.
  const long budget_ms = std::max(1L, static_cast<long>(std::floor(request.time_budget_ms)));
  DmtxTime deadline = dmtxTimeAdd(dmtxTimeNow(), budget_ms);
  // Wrap the view without copying: width, height and the row stride of the parent buffer.
  DmtxImage* image = dmtxImageCreate(const_cast<unsigned char*>(image_mono8.ptr<unsigned char>(0)), image_mono8.cols,
                                     image_mono8.rows, DmtxPack8bppK);
  if (!image) return codes;
  dmtxImageSetProp(image, DmtxPropRowPadBytes, static_cast<int>(image_mono8.step[0]) - image_mono8.cols);
  // Orientation. libdmtx addresses pixels y-up: with DmtxPropImageFlip = DmtxFlipNone (its
  // default) it reads our top-row-first buffer as an upright image and reports coordinates with
  // y = 0 at the bottom row; with DmtxFlipY it sees the symbol mirrored and (libdmtx 0.7.7) does
  // not decode it at all, so FlipNone is set explicitly and y is mapped back below. Checked by
  // test_pipeline (OrientationFromCodeAndFromCornerMark: a code's L orients the grid right;
  // CraftedMisreadsAreRefused: a mirrored L does not fit the grid).
  dmtxImageSetProp(image, DmtxPropImageFlip, DmtxFlipNone);
  DmtxDecode* decoder = dmtxDecodeCreate(image, 1);
  if (!decoder) {
    dmtxImageDestroy(&image);
    return codes;
  }
  dmtxDecodeSetProp(decoder, DmtxPropSymbolSize, DmtxSymbol10x10 + (request.code_modules - 10) / 2);
  if (request.min_edge_px > 0) dmtxDecodeSetProp(decoder, DmtxPropEdgeMin, request.min_edge_px);
  if (request.max_edge_px > 0) dmtxDecodeSetProp(decoder, DmtxPropEdgeMax, request.max_edge_px);
  dmtxDecodeSetProp(decoder, DmtxPropScanGap, request.scan_gap_px);
  dmtxDecodeSetProp(decoder, DmtxPropSquareDevn, request.square_deviation_deg);
  dmtxDecodeSetProp(decoder, DmtxPropEdgeThresh, request.edge_threshold);
  const double bottom_row = image_mono8.rows - 1;
  while (static_cast<int>(codes.size()) < request.max_codes) {
    DmtxRegion* region = dmtxRegionFindNext(decoder, &deadline);
    if (!region) {
      // NULL is returned both at the end of the scan and at the deadline; tell them apart.
      if (timed_out && dmtxTimeExceeded(deadline)) *timed_out = true;
      break;
    }
    DmtxMessage* message = dmtxDecodeMatrixRegion(decoder, region, DmtxUndefined);
    if (message) {
      RawCode code;
      code.payload.assign(reinterpret_cast<const char*>(message->output), message->outputIdx);
      const DmtxVector2 unit[4] = {{0, 0}, {1, 0}, {1, 1}, {0, 1}};
      for (int i = 0; i < 4; ++i) {
        DmtxVector2 in = unit[i], out;
        dmtxMatrix3VMultiply(&out, &in, region->fit2raw);
        code.corners[i] = cv::Point2f(static_cast<float>(out.X), static_cast<float>(bottom_row - out.Y));
      }
      codes.push_back(code);
      dmtxMessageDestroy(&message);
    }
    dmtxRegionDestroy(&region);
    if (dmtxTimeExceeded(deadline)) {
      if (timed_out) *timed_out = true;
      break;
    }
  }
  dmtxDecodeDestroy(&decoder);
  dmtxImageDestroy(&image);
  return codes;
}

std::string CodeReaderParams::validate() const {
  std::ostringstream why;
  auto check = [&why](bool ok, const char* name, double value, const char* range) {
    if (!ok && why.tellp() == 0) why << name << " = " << value << ": must be " << range;
  };
  check(time_budget_ms >= 1 && time_budget_ms <= 1000, "time_budget_ms", time_budget_ms, "in [1, 1000]");
  check(max_codes >= 1 && max_codes <= 8, "max_codes", max_codes, "in [1, 8]");
  check(upscale_below_module_px >= 0 && upscale_below_module_px <= 20, "upscale_below_module_px",
        upscale_below_module_px, "in [0, 20]");
  check(edge_tolerance >= 0 && edge_tolerance <= 1, "edge_tolerance", edge_tolerance, "in [0, 1]");
  check(scan_gap_px >= 1 && scan_gap_px <= 32, "scan_gap_px", scan_gap_px, "in [1, 32]");
  check(square_deviation_deg >= 0 && square_deviation_deg <= 89, "square_deviation_deg", square_deviation_deg,
        "in [0, 89]");
  check(edge_threshold >= 1 && edge_threshold <= 100, "edge_threshold", edge_threshold, "in [1, 100]");
  check(grid_module_px >= 2 && grid_module_px <= 12, "grid_module_px", grid_module_px, "in [2, 12]");
  check(zxing_module_px >= 2 && zxing_module_px <= 16, "zxing_module_px", zxing_module_px, "in [2, 16]");
  if (why.tellp() == 0) {
    const std::string match_error = match.validate();
    if (!match_error.empty()) why << "match_" << match_error;
  }
  const int backend = static_cast<int>(decoder_backend);
  check(backend == 0 || backend == 1, "decoder_backend", backend, "0 (libdmtx) or 1 (zxing)");
  if (why.tellp() == 0 && decoder_backend == DecoderBackend::kZxing && !zxingAvailable())
    why << "decoder_backend = 1 (zxing): this build has no zxing-cpp (install libzxing-dev and rebuild with "
           "GROUND_NODE_LOCALIZATION_WITH_ZXING=ON, or use decoder_backend = 0, libdmtx)";
  return why.str();
}

std::vector<std::string> CodeReadResult::acceptedPayloads() const {
  std::vector<std::string> out;
  for (const auto& c : codes)
    if (c.accepted) out.push_back(c.payload);
  return out;
}

std::vector<std::string> CodeReadResult::refusedPayloads() const {
  std::vector<std::string> out;
  for (const auto& c : codes)
    if (!c.accepted) out.push_back(c.payload);
  return out;
}

CodeReader::CodeReader(const NodeModel& model, const NodeMap* node_map, const CodeReaderParams& params,
                       std::unique_ptr<CodeDecoder> decoder)
    : model_(model), node_map_(node_map), params_(params), decoder_(std::move(decoder)),
      matcher_(model, node_map, params.match) {
  const std::string error = params.validate();
  if (!error.empty()) throw std::invalid_argument("CodeReader: " + error);
  if (!decoder_) {
    if (params_.decoder_backend == DecoderBackend::kZxing)
      decoder_ = std::make_unique<ZXingCodeDecoder>();
    else
      decoder_ = std::make_unique<DmtxCodeDecoder>();
  }
}

std::string CodeReader::checkPayload(const std::string& payload, const NodeModel& model, const NodeMap* node_map,
                                     long long* node_id, int* cell) {
  if (node_id) *node_id = -1;
  if (cell) *cell = -1;
  // Any bytes may come out of a decoder (a misread, a foreign code): no exception, no read past
  // the payload. The model bounds id_digits (1..9), but this is static and may see any model, so
  // the id is accumulated here, bounded to 18 digits, rather than parsed by std::stoll.
  if (model.id_digits < 1 || model.id_digits > 18) return "format";
  if (payload.size() != static_cast<std::size_t>(model.id_digits) + 1) return "format";
  for (char ch : payload)
    if (ch < '0' || ch > '9') return "format";
  long long id = 0;
  for (int i = 0; i < model.id_digits; ++i) id = id * 10 + (payload[static_cast<std::size_t>(i)] - '0');
  const int c = payload.back() - '0';
  if (node_id) *node_id = id;
  if (cell) *cell = c;
  if (c < 1 || c > 8) return "cell_index";
  if (node_map && !node_map->find(id)) return "unknown_id";
  return "";
}

long long CodeReader::resolveAgreement(std::vector<DecodedCode>* codes) {
  std::map<long long, int> votes;
  int accepted = 0;
  for (const auto& c : *codes)
    if (c.accepted) {
      ++votes[c.node_id];
      ++accepted;
    }
  if (votes.empty()) return -1;
  long long winner = votes.begin()->first;
  int best = 0;
  for (const auto& [id, n] : votes)
    if (n > best) {
      best = n;
      winner = id;
    }
  // One id only: agreed. Several: the winner must have at least two votes and a strict majority.
  const bool agreed = votes.size() == 1 || (best >= 2 && 2 * best > accepted);
  for (auto& c : *codes) {
    if (!c.accepted) continue;
    if (!agreed || c.node_id != winner) {
      c.accepted = false;
      c.refusal = "disagreement";
    }
  }
  // Two codes of one node cannot both claim the same cell.
  if (agreed) {
    std::map<int, int> per_cell;
    for (const auto& c : *codes)
      if (c.accepted) ++per_cell[c.cell];
    for (auto& c : *codes)
      if (c.accepted && per_cell[c.cell] > 1) {
        c.accepted = false;
        c.refusal = "disagreement";
      }
  }
  for (const auto& c : *codes)
    if (c.accepted) return c.node_id;
  return -1;
}

CodeReadResult CodeReader::readWithGrid(const cv::Mat& image, const NodeGrid& grid, CodeReadResult result,
                                        Stopwatch stopwatch) {
  // Lattice axes: one pitch along lattice +x and +y, in image pixels.
  const auto& l = grid.lattice_px;
  cv::Point2d x_axis(0, 0), y_axis(0, 0);
  for (int r = 0; r < 3; ++r) x_axis += cv::Point2d(l[3 * r + 2] - l[3 * r]) * (0.5 / 3);
  for (int c = 0; c < 3; ++c) y_axis += cv::Point2d(l[c] - l[6 + c]) * (0.5 / 3);
  const double modules_per_pitch = model_.cell_pitch / model_.moduleSize();
  const double m =
      params_.decoder_backend == DecoderBackend::kZxing ? params_.zxing_module_px : params_.grid_module_px;
  // Patch: the code and a quiet zone of 2 modules (the white gap to the next cell is wider).
  const int side = static_cast<int>(std::lround((model_.code_modules + 4) * m));
  DecodeRequest request;
  request.code_modules = model_.code_modules;
  request.min_edge_px = static_cast<int>(std::floor(model_.code_modules * m * 0.7));
  request.max_edge_px = static_cast<int>(std::ceil(model_.code_modules * m * 1.3));
  request.max_codes = 1;
  request.scan_gap_px = params_.scan_gap_px;
  request.square_deviation_deg = params_.square_deviation_deg;
  request.edge_threshold = params_.edge_threshold;
  // Centre first: it is never the solid cell; then the edge cells, then the corners.
  const int order[9] = {4, 1, 3, 5, 7, 0, 2, 6, 8};
  int decoded = 0;
  for (int cell : order) {
    const double remaining = params_.time_budget_ms - stopwatch.elapsedMs();
    if (remaining < 1.0) {
      result.timed_out = true;
      break;
    }
    if (decoded >= params_.max_codes) break;
    // Patch pixel (u, v) -> image: centre + s * x_axis / modules_per_pitch - t * y_axis / modules_per_pitch,
    // (s, t) the module coordinates from the patch centre (patch rows run along lattice -y).
    const cv::Point2d ux = x_axis * (1.0 / (modules_per_pitch * m));
    const cv::Point2d uy = -y_axis * (1.0 / (modules_per_pitch * m));
    const cv::Point2d centre(l[cell]);
    const double c0 = (side - 1) / 2.0;
    cv::Matx23d patch_to_image(ux.x, uy.x, centre.x - c0 * (ux.x + uy.x), ux.y, uy.y, centre.y - c0 * (ux.y + uy.y));
    cv::warpAffine(image, patch_, patch_to_image, cv::Size(side, side), cv::INTER_CUBIC | cv::WARP_INVERSE_MAP,
                   cv::BORDER_REPLICATE);
    request.time_budget_ms = remaining;
    bool timed_out = false;
    std::vector<RawCode> raw = decoder_->decode(patch_, request, &timed_out);
    result.timed_out = result.timed_out || timed_out;
    for (const auto& r : raw) {
      DecodedCode code;
      code.payload = r.payload;
      cv::Point2f sum(0, 0);
      for (int i = 0; i < 4; ++i) {
        const cv::Vec3d p(r.corners[i].x, r.corners[i].y, 1.0);
        const cv::Vec2d q = patch_to_image * p;
        code.corners[i] = cv::Point2f(static_cast<float>(q[0]), static_cast<float>(q[1]));
        sum += code.corners[i];
      }
      code.centre = sum * 0.25f;
      code.refusal = checkPayload(code.payload, model_, node_map_, &code.node_id, &code.cell);
      code.accepted = code.refusal.empty();
      result.codes.push_back(code);
      ++decoded;
    }
  }
  result.node_id = resolveAgreement(&result.codes);
  result.times.push_back({"decode", stopwatch.elapsedMs()});
  return result;
}

bool identityNeedsCodes(const std::string& tracking_reason) {
  if (tracking_reason.empty()) return false;
  if (tracking_reason.rfind("verification_failed", 0) == 0) return false;
  // The odometry missing at the frame (it waited odometry_timeout in vain: a silence): the fix could not
  // restart the estimate. After the silence matching runs again; a frame stamped inside it is one without
  // odometry to the Localizer, so no fix pairs with odometry that tf interpolated across it.
  if (tracking_reason == "odometry_missing") return false;
  return tracking_reason != "no_node_in_view" && tracking_reason != "ambiguous_window" &&
         tracking_reason != "window_too_large";
}

void CodeReader::matchCodes(const cv::Mat& image, const NodeGrid& grid, long long tracked_node_id,
                            CodeReadResult* result) {
  Stopwatch stopwatch;
  result->match = matcher_.match(image, grid, tracked_node_id);
  if (result->match.attempted) result->times.push_back({"code_match", stopwatch.elapsedMs()});
  if (!result->match.matched) return;
  for (const MatchedCode& m : result->match.codes) {
    DecodedCode code;
    code.payload = model_.payload(result->match.node_id, m.cell);
    code.corners = m.corners;
    code.centre = m.centre;
    code.matched = true;
    code.refusal = checkPayload(code.payload, model_, node_map_, &code.node_id, &code.cell);
    code.accepted = code.refusal.empty();
    result->codes.push_back(code);
  }
  result->node_id = resolveAgreement(&result->codes);
}

CodeReadResult CodeReader::read(const cv::Mat& image, const NodeRoi& roi, const NodeGrid* grid,
                                bool identity_unknown, long long tracked_node_id) {
  CodeReadResult result = decode(image, roi, grid);
  // Only where nothing else can name the node (or the track's name rests on an unconfirmed start).
  if (identity_unknown && result.node_id < 0 && grid && grid->found && !image.empty())
    matchCodes(image, *grid, tracked_node_id, &result);
  return result;
}

CodeReadResult CodeReader::decode(const cv::Mat& image, const NodeRoi& roi, const NodeGrid* grid) {
  CodeReadResult result;
  Stopwatch stopwatch;
  const cv::Rect rect = clipToImage(roi.rect, image.size());
  if (rect.area() <= 0 || image.empty()) {
    result.skipped_because = "no_roi";
    result.times.push_back({"decode", stopwatch.elapsedMs()});
    return result;
  }
  if (!roi.sharp && !params_.decode_blurred) {
    result.skipped_because = "blurred";
    result.times.push_back({"decode", stopwatch.elapsedMs()});
    return result;
  }
  result.attempted = true;
  if (grid && grid->found) return readWithGrid(image, *grid, result, stopwatch);
  const cv::Mat view = image(rect);
  // Expected code side from the ROI's sticker estimate, bounded by the camera geometry.
  double code_px = roi.sticker_px > 0 ? roi.sticker_px * model_.cell_size / model_.sticker_size
                                      : std::sqrt(std::max(1.0f, roi.min_code_px) * std::max(1.0f, roi.max_code_px));
  const double module_px = code_px / model_.code_modules;
  double scale = 1.0;
  const cv::Mat* searched = &view;
  if (params_.upscale_below_module_px > 0 && module_px < params_.upscale_below_module_px) {
    scale = 2.0;
    cv::resize(view, upscaled_, cv::Size(), scale, scale, cv::INTER_LINEAR);
    searched = &upscaled_;
  }
  DecodeRequest request;
  request.code_modules = model_.code_modules;
  // The sticker estimate is rough (perspective, clusters): the range spans edge_tolerance either
  // side, widened to the geometric bounds of the ROI.
  double min_edge = code_px * (1.0 - params_.edge_tolerance);
  double max_edge = code_px * (1.0 + params_.edge_tolerance);
  if (roi.min_code_px > 0) min_edge = std::max(min_edge, 0.8 * roi.min_code_px);
  if (roi.max_code_px > 0) max_edge = std::min(max_edge, 1.2 * roi.max_code_px);
  if (max_edge < min_edge) std::swap(min_edge, max_edge);
  request.min_edge_px = static_cast<int>(std::floor(min_edge * scale));
  request.max_edge_px = static_cast<int>(std::ceil(max_edge * scale * 1.42));  // diagonal when turned 45 degrees
  request.time_budget_ms = params_.time_budget_ms - stopwatch.elapsedMs();
  request.max_codes = params_.max_codes;
  request.scan_gap_px = params_.scan_gap_px;
  request.square_deviation_deg = params_.square_deviation_deg;
  request.edge_threshold = params_.edge_threshold;
  std::vector<RawCode> raw = decoder_->decode(*searched, request, &result.timed_out);
  for (const auto& r : raw) {
    DecodedCode code;
    code.payload = r.payload;
    cv::Point2f sum(0, 0);
    for (int i = 0; i < 4; ++i) {
      // Back to raw frame pixels (pixel centres).
      code.corners[i] = cv::Point2f(static_cast<float>((r.corners[i].x + 0.5) / scale - 0.5 + rect.x),
                                    static_cast<float>((r.corners[i].y + 0.5) / scale - 0.5 + rect.y));
      sum += code.corners[i];
    }
    code.centre = sum * 0.25f;
    code.refusal = checkPayload(code.payload, model_, node_map_, &code.node_id, &code.cell);
    code.accepted = code.refusal.empty();
    result.codes.push_back(code);
  }
  result.node_id = resolveAgreement(&result.codes);
  result.times.push_back({"decode", stopwatch.elapsedMs()});
  return result;
}

}  // namespace ground_node_localization
