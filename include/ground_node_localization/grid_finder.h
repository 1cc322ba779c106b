// Stage 2b of the core pipeline: the 3 x 3 grid of cells in the node's region of interest, before
// the orientation is known. CodeReader decodes cell by cell on it, PoseEstimator orients it and
// solves the pose from it.
//
// The paper's way: the ROI is resized so that a code spans `work_code_px`, opened (morphologyEx,
// 3 iterations: the codes' light modules vanish, each cell becomes a dark blob), rescaled to -0.5
// (white) .. +0.5 (black), correlated with an elliptic "double kernel" (dark ellipse in a white
// ring) sized from the expected code size, thresholded relative to the maximum; the peak centroids
// feed cv::findCirclesGrid (3 x 3 symmetric). When it fails (it does on grids turned near 45
// degrees) a lattice search over the strongest peaks takes over. The nine centres are then refined
// to sub-pixel in the raw image and ordered with the handedness a camera above the floor sees
// (node +x to +y turns counter-clockwise on the floor, clockwise in the y-down image).
#pragma once

#include <array>
#include <string>

#include <opencv2/core.hpp>

#include "ground_node_localization/camera_model.h"
#include "ground_node_localization/node_detector.h"
#include "ground_node_localization/node_model.h"
#include "ground_node_localization/pipeline_types.h"

namespace ground_node_localization {

struct GridFinderParams {
  double work_code_px = 12.0;        ///< [5, 40] the ROI is resized so that a code spans this many pixels
  int opening_iterations = 3;        ///< [0, 10] morphological opening iterations (3x3 kernel)
  double kernel_aspect = 0.8;        ///< [0.2, 1] minor/major axis ratio of the kernel's ellipse (foreshortening)
  double kernel_ring_ratio = 1.6;    ///< [1.1, 3] outer ring diameter / inner ellipse diameter
  double peak_threshold = 0.45;      ///< [0.05, 0.95] correlation kept above this fraction of its maximum
  int max_peaks = 24;                ///< [9, 100] strongest peaks considered
  bool use_find_circles_grid = true; ///< [bool] try cv::findCirclesGrid first (the paper)
  bool lattice_fallback = true;      ///< [bool] lattice search when findCirclesGrid fails
  double lattice_tolerance = 0.25;   ///< [0.05, 0.5] a peak matches a lattice node within this fraction of the pitch
  int code_size_hypotheses = 5;      ///< [1, 7] code sizes tried between the ROI's estimate bounds
  bool refine_edges = true;          ///< [bool] finish the sub-pixel refinement on the cells' edges (each at half
                                     ///< its own darkness); false: darkness centroid only (pulled ~0.1 module
                                     ///< towards the finder L under blur)
  double refine_window = 0.8;        ///< [0.3, 1.0] sub-pixel refinement window, fraction of the cell pitch
  double oblique_stretch = 1.0;      ///< [1, 4] when no grid is found upright, search the region once more stretched
                                     ///< vertically by this factor: nodes seen at a slant of about 1 / it (2.5:
                                     ///< slants of 0.25 - 0.55, as crouching); 1 (default): upright only. Opt-in:
                                     ///< with 2.5 a planted sticker's id was once taken as decoded (README)
  double edge_weight = 0.0;          ///< [0, 2] verification: weight of the sticker's edge in the lattice score
                                     ///< (its white margin past the outer cells, and the floor one pitch beyond
                                     ///< them, where no cell answers): a lattice one pitch off puts the margin on
                                     ///< the floor or the floor places on real cells. 0 (default): not scored;
                                     ///< opt-in (1) until the fusion_bag_partial rostest's drop is understood
  double solid_tiebreak_ratio = 0.75;  ///< [0, 1] verification, when lattices a pitch apart fit about equally and the
                                       ///< sticker's edge does not tell: the one whose cell 0 is the darkest of its
                                       ///< cells in view, every other under this share of its darkness (0: off).
                                       ///< Also moves a chosen lattice whose clean solid square lies on another
                                       ///< of its cells (verify)
  double occluded_cell_asymmetry = 0.5;  ///< [0, 1] verification: a found cell whose paper just past its code, either
                                         ///< side, along a lattice axis, differs by more than this share of the
                                         ///< cell's own darkness is dropped as partly under an occluder (its centre
                                         ///< pulled towards the part in view); 0: off
  double margin_paper_ratio = 0.8;   ///< [0, 1] verification, when lattices a pitch apart fit about equally on a
                                     ///< node cut by the border: the one whose white margin past its outer cells
                                     ///< is paper (each point's grey at least this fraction of the paper's between
                                     ///< the cells) and with no cell a pitch beyond is taken if it alone is; one
                                     ///< pitch off, one or the other fails. 0: never (such a frame gives no fix)
  double blur_fit_min_pitches = 0.6; ///< [0, 10] verification: when the predicted smear is at least this many
                                     ///< cell pitches, the cells run into bands: the whole smeared sticker is
                                     ///< fitted first (fitBlurred), the lattice only when that fails; 0: never
  bool blur_fit_after_lattice = true;  ///< [bool] when the lattice fails on a smear too short to call for the
                                       ///< fit first, fit it anyway if a smear up to kBlurFitMaxSmearFactor
                                       ///< times the predicted would call for it (an exposure longer than
                                       ///< assumed: the fit measures it, node_tracker.h verifyPredictedNode)
  double verify_smear_share = 1.0;   ///< [0, 1] verification's cell kernel is smeared along this share of the
                                     ///< predicted smear (README "Known limits": 0.4 traded one occluded
                                     ///< walk's lost frames for another's 5 cm fix)
  int blur_fit_iterations = 12;      ///< [1, 50] Gauss-Newton iterations of that fit
  double blur_fit_min_r2 = 0.6;      ///< [0, 1] the fitted picture must explain this share of the grey levels'
                                     ///< variance around the sticker (the floor's texture is the rest)
  double blur_fit_outlier_sigmas = 4.685;  ///< [0, 20] > 0: that fit is robust (Tukey's weight, residuals past
                                           ///< this many robust sigmas count for nothing), an occluder over part
                                           ///< of the smeared sticker left out, not fitted; 0: least squares
  double blur_fit_min_inlier_share = 0.6;  ///< [0, 1] ... then at least this share of the sticker's pixels must
                                           ///< be inliers, and a cell counts only if half of its pixels are
  double blur_fit_max_side_shift = 0.1;  ///< [0, 2] > 0: that fit is refused when leaving out one side of the
                                         ///< sticker (past its outer codes) would move a cell by more than this
                                         ///< many pitches (an occluder's edge taken for the sticker's end); 0: off
  double blur_fit_sigma_px = 0.25;   ///< [0.1, 20] image error of a cell placed by that fit, raw pixels, ...
  double blur_fit_sigma_per_blur = 0.0;  ///< [0, 1] ... plus this share of the smear's length (0: none)

  std::string validate() const;
};

/// What verification (GridFinder::verify) is seeded with: a node predicted by the tracker (node_tracker.h).
/// Verification scores the cells whose predicted centre lies this many code sides inside the image: the
/// whole code and a twentieth to spare (0.6 lost the frames whose border row lay within its tenth; 0.5
/// scored cells the border cuts: one tracked fix 8.8 cm off in
/// NodeTracker.VerificationFindsThePredictedNodeNeverAWrongOne).
constexpr double kCellInViewMarginCodes = 0.55;
/// Which cells it measures is decided where the lattice fits: each cell whose centre lies this many code
/// sides inside the image there is refined, and counts only when the code around its refined centre lies
/// whole in the image. Lenient, because the fitted place of a cell next to the border leans outwards (up to
/// a quarter code measured on the standing walk, whose node sat in that band for seconds); a code the border
/// cuts has its refined centre in the part left in view, less than half a code inside, and is refused.
constexpr double kCellCandidateMarginCodes = 0.25;

/// fitBlurred searches the smear's length from 0.5 to this many times the predicted one.
constexpr double kBlurFitMaxSmearFactor = 2.5;

struct GridPrediction {
  std::array<cv::Point2f, 9> cells_px{};  ///< predicted cell centres, raw pixels, the node's cell order 0..8
  std::array<cv::Point2f, 4> corners_px{};  ///< predicted sticker corners, raw pixels, node frame (-,-) (+,-) (+,+) (-,+)
  cv::Rect window;                        ///< where the cells must be, raw pixels (unclipped)
  double code_px = 0.0;                   ///< predicted code side, raw pixels
  double search_radius_px = 0.0;          ///< how far the grid may lie from the prediction, raw pixels
  double centre_sigma_px = 0.0;           ///< 1 sigma of the predicted centre (largest axis), raw pixels: a
                                          ///< lattice one pitch off is ambiguous only where the prediction
                                          ///< does not clearly prefer the best one
  cv::Vec2d blur_px{0.0, 0.0};            ///< expected travel of a cell during the exposure, raw pixels
  int min_cells = 9;                      ///< cells to find (fewer than 9: a node cut by the border or occluded)
  Pose node_in_camera;                    ///< the predicted pose (optical frame), for fitBlurred's tilt
  double tilt_sigma_rad = 0.0;            ///< of its roll and pitch against the floor; 0: no pose predicted
};

class GridFinder {
 public:
  /// Throws std::invalid_argument on bad params.
  GridFinder(const NodeModel& model, const GridFinderParams& params);

  /// The 3 x 3 grid in the ROI. `image`: mono8 raw frame (any step, not copied). Thread-safe (const).
  NodeGrid find(const cv::Mat& image, const NodeRoi& roi, const CameraModel& camera) const;

  /// Verification instead of search: the predicted lattice is matched against the cells' response in
  /// the window (the best shift within search_radius_px, a lattice one pitch away clearly worse), each
  /// cell is then refined to sub-pixel as in find(). The result is labelled (cell order = the node's)
  /// and may be partial (cell_found); found when at least min_cells cells are. Thread-safe (const).
  NodeGrid verify(const cv::Mat& image, const GridPrediction& prediction, const CameraModel& camera) const;

  /// Verification under heavy motion blur: the whole sticker (paper, solid cell, the codes' mean grey),
  /// smeared along prediction.blur_px (its length searched from 0.5 to 2.5 times the predicted), is
  /// aligned to the image (translation search within search_radius_px, then a similarity correction
  /// and the grey levels by Gauss-Newton); the cells follow
  /// from the corrected placement. Labelled, by_blur_model, pixel_sigma_px set. Thread-safe (const).
  NodeGrid fitBlurred(const cv::Mat& image, const GridPrediction& prediction) const;
  /// Whether the prediction's smear, times `smear_factor`, reaches blur_fit_min_pitches (and not past the
  /// longest smear fitted): with 1, whether fitBlurred runs before the lattice; with a larger factor,
  /// whether a smear that much longer than predicted would call for it.
  bool blurCallsForModel(const GridPrediction& prediction, double smear_factor = 1.0) const;
  /// Whether a fitted grid's own smear (smear_factor times the predicted) calls for the smeared-sticker
  /// model: a fit tried after the lattice failed counts only then.
  bool fittedSmearCallsForModel(const GridPrediction& prediction, const NodeGrid& grid) const;

  const GridFinderParams& params() const { return params_; }

 private:
  void refineCentres(const cv::Mat& image, std::array<cv::Point2d, 9>* lattice) const;
  NodeGrid fitBlurredUnchecked(const cv::Mat& image, const GridPrediction& prediction) const;
  bool cellResponse(const cv::Mat& view, double code_px, const cv::Vec2d& blur_px, cv::Mat* response,
                    double* scale) const;

  NodeModel model_;
  GridFinderParams params_;
};

}  // namespace ground_node_localization
