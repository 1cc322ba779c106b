// Identification of a node whose codes are too small or soft to decode: the node map names every
// payload that can be on the floor, so instead of reading the codes, the matcher asks which map
// node's eight codes best explain the pixels (maximum likelihood over a finite set).
//
// Model: a pixel is an affine function (white level, contrast; fitted per cell) of the share of
// dark modules its footprint covers, the footprint being the pixel's area blurred by a Gaussian
// (the optics, the focus, a slight smear). The geometry comes from the found grid (a homography
// from the node plane to raw pixels through the nine cell centres), so the modules fall where the
// grid says; the blur's width is the one the solid cell fits best. Every (node, turn)
// hypothesis is scored by the residual sum of squares over the eight code cells. The best one is
// accepted only when its log-likelihood ratio over the runner-up (another node, or the same node
// turned) reaches a threshold, with the noise variance taken from the best fit itself (so model
// error counts as noise: conservative). A match is then reported as codes of the cells the model
// explains, which PoseEstimator checks like decoded ones (agreement, grid position, finder L).
//
// It runs only where it is needed (CodeReader::read): a grid on which no code decoded, of a frame
// whose node nothing else can name, or whose tracked name rests on an unconfirmed start; and a map
// small enough to score whole (CodeMatcherParams::max_candidates). ROS-free.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <unordered_map>
#include <vector>

#include <opencv2/core.hpp>

#include "ground_node_localization/node_map.h"
#include "ground_node_localization/node_model.h"
#include "ground_node_localization/pipeline_types.h"

namespace ground_node_localization {

struct CodeMatcherParams {
  bool enabled = true;                      ///< [bool] match the codes against the map when none decodes
  double min_log_likelihood_ratio = 40.0;   ///< [1, 10000] the best node must beat the runner-up by this much
  double max_misfit_share = 0.5;            ///< [0, 1] ... and no symbol outside the map may beat it by more than
                                            ///< this share of that ratio (a sticker missing from the map, a
                                            ///< misprint: it matches the map node whose payload is nearest)
  int max_candidates = 3000;                ///< [1, 1000000] maps with more nodes are not matched whole (the
                                            ///< cost grows with the map: 13 - 15 ms with 300 nodes, 50 - 120 ms
                                            ///< with 3000, one core; the first call encodes every symbol) ...
  double near_radius_m = 10.0;              ///< (0, 1000] ... only the nodes this near a tracked node (an
                                            ///< unconfirmed start's), on a map larger than that
  double min_cell_explained = 0.25;         ///< [0, 1] a cell counts as a matched code when the model explains
                                            ///< this share of its pixel variance (a code under a shoe does not)
  double max_module_px = 6.0;               ///< [0.5, 50] only codes smaller than this many pixels per module
                                            ///< (larger ones decode when they can be read at all)

  std::string validate() const;
};

/// One matched code (the cell of the best hypothesis), with where the hypothesis puts it.
struct MatchedCode {
  int cell = 0;                             ///< 1..8
  std::array<cv::Point2f, 4> corners;       ///< raw pixels, RawCode's order (finder L corner first)
  cv::Point2f centre;
  double explained = 0.0;                   ///< share of the cell's pixel variance the model explains
};

struct CodeMatch {
  bool attempted = false;
  bool matched = false;
  std::string detail;                       ///< why not, or a summary of the decision
  long long node_id = -1;                   ///< best hypothesis
  int turn = 0;                             ///< its turn: lattice order -> node cell order (0..3)
  long long runner_up_id = -1;              ///< the best hypothesis naming another node or turn
  int runner_up_turn = 0;
  double log_likelihood_ratio = 0.0;        ///< best over runner-up
  double misfit = 0.0;                      ///< log-likelihood ratio of a symbol outside the map over the best
  double blur_sigma_px = 0.0;               ///< the Gaussian width the best hypothesis fitted
  double module_px = 0.0;                   ///< pixels per module on this grid
  int candidates = 0;                       ///< candidate nodes
  std::vector<MatchedCode> codes;           ///< the cells that count as codes (matched only)
};

class CodeMatcher {
 public:
  /// `node_map` must outlive the matcher.
  CodeMatcher(const NodeModel& model, const NodeMap* node_map, const CodeMatcherParams& params);

  /// Scores every map node against the codes of `grid` (found; lattice in raw pixels) on `image`
  /// (mono8, any step). A labelled grid (a tracked one, in the predicted node's cell order) is scored
  /// in all four turns like any other, its homography from its measured cells.
  /// `near_node_id` >= 0: the frame's tracked node; on a map larger than max_candidates only the nodes
  /// within near_radius_m of it are scored (without it such a map is not matched).
  CodeMatch match(const cv::Mat& image, const NodeGrid& grid, long long near_node_id = -1);

  const CodeMatcherParams& params() const { return params_; }

  /// Dark modules of cell `cell`'s symbol for node `id`, row-major from the top row (cached).
  const std::vector<std::uint8_t>& symbol(long long id, int cell);

 private:
  NodeModel model_;
  const NodeMap* node_map_;
  CodeMatcherParams params_;
  struct Symbols {
    std::array<std::vector<std::uint8_t>, 8> bits;            // cells 1..8
    std::array<std::vector<std::uint16_t>, 8> interior_dark;  // their dark modules inside the border
  };
  const Symbols& symbols(long long id);
  std::vector<int> border_dark_;  // the border's dark modules, shared by every symbol
  std::unordered_map<long long, Symbols> symbols_;
};

}  // namespace ground_node_localization
