// Stage 2 of the core pipeline: read the DataMatrix codes inside the region of interest and
// validate their payloads.
//
// The decoder sits behind CodeDecoder: zxing-cpp (zxing_decoder.h; the default where the build has
// it) or libdmtx (the default of a build without zxing-cpp), chosen by
// CodeReaderParams::decoder_backend (or passed to the constructor). The
// libdmtx search runs under a hard time budget (the DmtxTime given to dmtxRegionFindNext),
// narrowed to the node model's symbol size and to the code edge lengths the camera geometry
// allows, on the ROI only (the image is wrapped, not copied). libdmtx addresses images y-up: with
// DmtxPropImageFlip = DmtxFlipNone it reads a top-row-first buffer upright and reports y from the
// bottom row (mapped back here); with DmtxFlipY libdmtx 0.7.7 sees the symbol mirrored and does
// not decode it. Either way the finder "L" comes out where it was printed (tested).
//
// Validation here: format (id_digits + 1 ASCII digits), cell index 1..8, id in the node map,
// agreement between the codes of one node. The last check, that a code's cell index matches where
// it sits in the grid, needs the grid and is done by PoseEstimator. Refused payloads are kept with
// their reason. A payload is evidence, never proof: small symbols get misread.
#pragma once

#include <array>
#include <memory>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

#include "ground_node_localization/camera_model.h"
#include "ground_node_localization/code_matcher.h"
#include "ground_node_localization/node_detector.h"
#include "ground_node_localization/node_map.h"
#include "ground_node_localization/node_model.h"
#include "ground_node_localization/pipeline_types.h"

namespace ground_node_localization {

/// A symbol the decoder read, before validation.
struct RawCode {
  std::string payload;
  /// Symbol corners in raw image pixels, in the symbol's own frame: [0] the corner of the finder L,
  /// [1] the end of the L's bottom arm, [2] the opposite corner, [3] the end of the L's left arm.
  /// In the node frame [0] -> [1] runs along +x and [0] -> [3] along +y.
  std::array<cv::Point2f, 4> corners;
};

/// What a decoder is asked to do.
struct DecodeRequest {
  int code_modules = 10;         ///< modules per side (square ECC 200)
  int min_edge_px = 0;           ///< symbol edge length range in the searched image, pixels (0 = any)
  int max_edge_px = 0;
  double time_budget_ms = 0.0;   ///< hard limit for the search
  int max_codes = 1;             ///< stop after this many symbols
  int scan_gap_px = 2;           ///< libdmtx scan gap
  int square_deviation_deg = 40; ///< libdmtx: largest deviation from a right angle (perspective)
  int edge_threshold = 10;       ///< libdmtx edge threshold [1, 100]
};

/// Decoder back end.
class CodeDecoder {
 public:
  virtual ~CodeDecoder() = default;
  virtual const char* name() const = 0;
  /// `image_mono8` may be a view into a larger buffer (any step). Corners in its pixels. Sets
  /// *timed_out when the budget ran out before the search ended.
  virtual std::vector<RawCode> decode(const cv::Mat& image_mono8, const DecodeRequest& request, bool* timed_out) = 0;
};

/// libdmtx back end.
class DmtxCodeDecoder : public CodeDecoder {
 public:
  const char* name() const override { return "libdmtx"; }
  std::vector<RawCode> decode(const cv::Mat& image_mono8, const DecodeRequest& request, bool* timed_out) override;
};

/// Which DataMatrix decoder CodeReader uses (CodeReaderParams::decoder_backend; the values are
/// cfg/CodeReader.cfg's enum).
enum class DecoderBackend : int {
  kLibdmtx = 0,  ///< libdmtx under the time budget (the default of a build without zxing-cpp)
  kZxing = 1,    ///< zxing-cpp (the default; only when built with it: zxingAvailable()); no time limit inside a call
};
const char* decoderBackendName(DecoderBackend backend);
/// kZxing when the core was built with zxing-cpp, else kLibdmtx (decided in the library, so that a
/// downstream package needs no compile definition of ours).
DecoderBackend defaultDecoderBackend();

/// Whether a frame searched for this reason (NodeRegion.tracking_reason, Pipeline's) has no other way
/// to its node's id than its codes: false when it was tracked ("") or its tracking state was trusted
/// (a failed verification, no node or several in the window: the odometry's projection names the
/// node), true otherwise (no state, untrusted, too old or uncertain, the track lost, tracking off).
bool identityNeedsCodes(const std::string& tracking_reason);

struct CodeReaderParams {
  /// [libdmtx, zxing] decoder of the symbols. zxing: every payload check (format, cell, id in
  /// the map, agreement, cell position and finder-L orientation in PoseEstimator) applies as for
  /// libdmtx; the libdmtx-only fields (scan_gap_px, square_deviation_deg, edge_threshold, the
  /// edge-length range) do not apply, the time budget is checked between cells only. validate()
  /// refuses zxing when the core was built without zxing-cpp. Default zxing: through the full
  /// pipeline on the same frames it named the node on 1.7 - 1.9x as many fixes as libdmtx, decoded
  /// ~10x faster and read no wrong payload (libdmtx 1 - 6 per 240 frames; README, benchmark_peers).
  DecoderBackend decoder_backend = defaultDecoderBackend();
  double time_budget_ms = 10.0;     ///< [1, 1000] hard limit of the symbol search per frame
  int max_codes = 2;                ///< [1, 8] stop after this many symbols
  bool decode_blurred = false;      ///< [bool] decode even when the blur gate says not sharp (paper: no)
  double upscale_below_module_px = 3.0;  ///< [0, 20] the ROI is enlarged (x2, bilinear) when a module is
                                         ///< expected smaller than this many pixels; 0 = never
  double edge_tolerance = 0.35;     ///< [0, 1] edge-length search range: expected code side -/+ this fraction
  int scan_gap_px = 2;              ///< [1, 32] libdmtx scan gap, pixels of the searched image
  int square_deviation_deg = 40;    ///< [0, 89] libdmtx square deviation
  int edge_threshold = 10;          ///< [1, 100] libdmtx edge threshold
  double grid_module_px = 4.0;      ///< [2, 12] pixels per module of the cell patches decoded with a grid (libdmtx)
  double zxing_module_px = 8.0;     ///< [2, 16] the same for the zxing backend (benchmark_peers: 8 decodes most)
  /// Naming a node whose codes do not decode by matching them against the map's (code_matcher.h),
  /// on searched grids of frames whose node the odometry cannot name (identityNeedsCodes).
  CodeMatcherParams match;

  std::string validate() const;
};

/// One payload read in the frame, validated.
struct DecodedCode {
  std::string payload;
  bool accepted = false;
  std::string refusal;             ///< why refused: "format", "cell_index", "unknown_id", "disagreement", "geometry"
  long long node_id = -1;          ///< parsed id (-1 when the format is wrong)
  int cell = -1;                   ///< parsed cell index (-1 when the format is wrong)
  std::array<cv::Point2f, 4> corners;  ///< raw pixels, see RawCode
  cv::Point2f centre;              ///< raw pixels
  bool matched = false;            ///< not decoded: the cell of the map node CodeMatcher matched
};

struct CodeReadResult {
  bool attempted = false;          ///< false: skipped (blurred frame, or no ROI)
  std::string skipped_because;     ///< "blurred", "no_roi", "no_grid" (Pipeline)
  bool timed_out = false;          ///< the budget ended the search
  std::vector<DecodedCode> codes;  ///< every payload read, accepted or refused
  long long node_id = -1;          ///< the id the accepted codes agree on, -1 when none
  CodeMatch match;                 ///< the matcher's decision (match.attempted false: not run)
  StageTimes times;                ///< "decode", "code_match" when the matcher ran

  std::vector<std::string> acceptedPayloads() const;
  std::vector<std::string> refusedPayloads() const;
};

class CodeReader {
 public:
  /// `node_map` may be null (then every well-formed id is accepted as far as the map goes; the
  /// tools always pass one). It must outlive the reader. `decoder` null = the one
  /// params.decoder_backend names (zxing-cpp by default, libdmtx without it); a given decoder is used as it is (the
  /// patch size still follows params.decoder_backend).
  CodeReader(const NodeModel& model, const NodeMap* node_map, const CodeReaderParams& params,
             std::unique_ptr<CodeDecoder> decoder = nullptr);

  /// Reads the codes in roi.rect of `image` (mono8, any step; not copied). With a `grid` (from
  /// GridFinder::find) each cell is resampled upright at `grid_module_px` per module
  /// (`zxing_module_px` with the zxing backend) and
  /// decoded on its own (faster and far more reliable on small codes); without, the decoder searches
  /// the whole ROI.
  /// `identity_unknown`: nothing but the codes can name this frame's node (identityNeedsCodes), or
  /// its tracked name rests on an unconfirmed start; when no code decodes on the grid, the codes are
  /// then matched against the map (params.match),
  /// also on a frame the blur gate kept from decoding. Matched cells come back as codes with
  /// `matched` set, checked like decoded ones.
  /// `tracked_node_id`: the node a tracked frame's prediction names (-1: none); on a map too large to
  /// match whole, the nodes near it are matched (CodeMatcher::match).
  CodeReadResult read(const cv::Mat& image, const NodeRoi& roi, const NodeGrid* grid = nullptr,
                      bool identity_unknown = false, long long tracked_node_id = -1);

  /// Refusal reason of one payload on its own ("" = well-formed, in range and in the map); fills id and cell.
  static std::string checkPayload(const std::string& payload, const NodeModel& model, const NodeMap* node_map,
                                  long long* node_id, int* cell);
  /// Agreement between codes: the accepted codes must name one id; the majority wins when at least
  /// two agree and outnumber the rest, else every disagreeing code is refused. Returns the agreed id or -1.
  static long long resolveAgreement(std::vector<DecodedCode>* codes);

  const CodeReaderParams& params() const { return params_; }
  const char* decoderName() const { return decoder_->name(); }

 private:
  NodeModel model_;
  const NodeMap* node_map_;
  CodeReaderParams params_;
  std::unique_ptr<CodeDecoder> decoder_;
  CodeMatcher matcher_;
  CodeReadResult decode(const cv::Mat& image, const NodeRoi& roi, const NodeGrid* grid);
  void matchCodes(const cv::Mat& image, const NodeGrid& grid, long long tracked_node_id, CodeReadResult* result);
  CodeReadResult readWithGrid(const cv::Mat& image, const NodeGrid& grid, CodeReadResult result, Stopwatch stopwatch);

  cv::Mat upscaled_;  // reused buffer
  cv::Mat patch_;     // reused buffer
};

}  // namespace ground_node_localization
