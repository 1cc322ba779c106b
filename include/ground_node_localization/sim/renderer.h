// Renders what the down camera sees of a Warehouse floor (ROS-free).
//
// The floor is a plane, so a frame is a distorted homography warp of a floor texture. Per frame
// the renderer synthesizes a texture tile in the undistorted image plane of the mid-exposure
// pose (one texel per pixel), evaluating the world-fixed procedural floor (concrete at
// several scales, stains, tyre marks, dust, lane lines, rack shadows) at each texel with detail
// finer than the texel faded out (no aliasing), paints the stickers with area-averaged codes
// pre-filtered to the local texel footprint, then remaps the tile once per sub-exposure pose
// and averages (motion blur from the motion itself), and finally applies lens blur, vignetting,
// exposure, gain, shot and read noise and 8-bit quantization. Everything is a pure function
// of the world seed, the poses, the conditions and the frame seed.
#pragma once

#include <array>
#include <cstdint>
#include <functional>
#include <utility>
#include <map>
#include <memory>
#include <vector>

#include <opencv2/core.hpp>

#include "ground_node_localization/sim/geometry.h"
#include "ground_node_localization/sim/warehouse.h"

namespace ground_node_localization {
namespace sim {

/// Light, sensor and optics of one frame.
struct ImagingConditions {
  double illuminance_lux = 500.0;
  double exposure_ms = 3.0;
  double gain = 0.0;                   ///< linear analog gain; <= 0: auto (white paper to ~190 DN)
  double electrons_per_lux_ms = 0.6;   ///< photo-electrons per pixel per lux*ms at albedo 1
  double electrons_per_dn = 40.0;      ///< conversion at gain 1
  double full_well_electrons = 12000.0;
  double read_noise_electrons = 6.0;
  double black_level_dn = 4.0;
  bool noise = true;                   ///< false: noiseless (geometry tests)
  double optics_blur_px = 0.7;         ///< Gaussian sigma of the lens point spread, pixels
  double vignetting = 0.35;            ///< relative brightness loss in the image corners
  int max_sub_exposures = 12;          ///< motion blur: sub-exposure poses at most
  double sub_exposure_step_px = 1.5;   ///< motion between neighbouring sub-exposure poses, at most
};

/// What the floor looks like (each feature can be switched off for a plain test floor).
struct FloorStyle {
  bool concrete = true;     ///< multi-scale texture
  bool stains = true;
  bool tyre_marks = true;
  bool dust = true;
  bool lines = true;        ///< painted lane lines of the warehouse
  bool shadows = true;      ///< rack shadows and ceiling-light modulation
  double base_albedo = 0.40;
  bool sticker_wear = true; ///< dirt and fading on the stickers
};

/// A node as the true camera sees it in one frame.
struct NodeInView {
  long long id = 0;                          ///< the node's true id (the map's)
  long long shown_id = 0;                    ///< id printed in its codes: `id` but at a planted misread
  std::array<cv::Vec2d, 4> sticker_corners;  ///< raw pixels, node frame (-,-) (+,-) (+,+) (-,+)
  std::array<cv::Vec2d, 9> cell_centres;     ///< raw pixels, cell order 0..8
  cv::Vec2d centre;                          ///< raw pixel of the node origin
  bool whole = false;                        ///< all four sticker corners inside the image
  int rotation = 0;                          ///< interface.md: node +x within 45 deg of +u, -v, -u, +v
  double code_px = 0;                        ///< mean side of a code, pixels
  double blur_px = 0;                        ///< travel of the node centre during the exposure, pixels
  double distance_m = 0;                     ///< optical centre to node origin
  Pose camera_in_node;                       ///< true optical frame in the node frame, mid-exposure
};

/// Which cells of a node the camera sees in one frame (simulate's _cells.csv). Bit k is cell k
/// (NodeModel::cellCentre order: row-major from the solid orientation cell 0).
struct NodeCells {
  long long id = 0;
  std::uint16_t in_view_mask = 0;  ///< the whole code (its four corners) inside the image: geometry only
  std::uint16_t visible_mask = 0;  ///< of those, the ones no occluder covers any part of
  double distance_m = 0;           ///< optical centre to node origin
};

struct RenderedFrame {
  cv::Mat image;                  ///< CV_8UC1, raw (distorted)
  std::vector<NodeInView> nodes;  ///< nodes at least partly in view, nearest first
  int sub_exposures = 1;
  double gain = 1.0;              ///< the gain used (auto or given)
  std::vector<std::pair<const char*, double>> stage_ms;  ///< time per rendering stage, ms
};

/// Pose of the camera's optical frame in the map at a fraction 0..1 of the exposure.
using ExposurePath = std::function<Pose(double fraction)>;

class Renderer {
 public:
  Renderer(std::shared_ptr<const Warehouse> warehouse, const CameraIntrinsics& optics, const FloorStyle& style = {});

  /// Renders one frame. `frame_seed` drives only the sensor noise.
  RenderedFrame render(const ExposurePath& camera_in_map, const ImagingConditions& conditions,
                       std::uint64_t frame_seed) const;
  /// The same with `occluders` painted over the floor and the stickers (simulate --occluders);
  /// with none, exactly the frame above.
  RenderedFrame render(const ExposurePath& camera_in_map, const ImagingConditions& conditions,
                       std::uint64_t frame_seed, const std::vector<FloorOccluder>& occluders) const;
  /// Ground truth only (no pixels): the nodes in view of the pose path.
  std::vector<NodeInView> nodesInView(const ExposurePath& camera_in_map) const;
  /// Ground truth only: the cells of every node with at least one cell centre inside the image
  /// at mid-exposure, nearest first, and which of them `occluders` hide.
  std::vector<NodeCells> cellsInView(const ExposurePath& camera_in_map,
                                     const std::vector<FloorOccluder>& occluders) const;

  const CameraIntrinsics& optics() const { return optics_; }
  const Warehouse& warehouse() const { return *warehouse_; }

 private:
  struct StickerMaster;
  struct Tile;
  const StickerMaster& stickerMaster(long long id) const;
  void paintFloor(Tile* tile) const;
  void paintStickers(Tile* tile) const;
  void paintOccluders(Tile* tile, const std::vector<FloorOccluder>& occluders) const;
  /// Nodes near the floor footprint of the view from `camera_in_map` (a superset of those in view).
  std::vector<const GroundNode*> candidateNodes(const Pose& camera_in_map) const;

  std::shared_ptr<const Warehouse> warehouse_;
  CameraIntrinsics optics_;
  FloorStyle style_;
  // Undistorted normalized coordinates of raw pixels (8 i + 3.5, 8 j + 3.5), i, j from -1: the
  // per-pose maps are exact there and interpolated between (the mapping is smooth).
  cv::Mat coarse_ray_x_, coarse_ray_y_;
  cv::Mat vignette_;     ///< squared radius from the principal point over the corner's (CV_32F)

  // Not thread-safe: one Renderer per thread.
  mutable std::map<long long, std::shared_ptr<StickerMaster>> sticker_cache_;
  mutable std::uint64_t sticker_clock_ = 0;
};

/// Gain that brings white paper (albedo 0.85) under `conditions` to about 190 DN.
double autoGain(const ImagingConditions& conditions);

}  // namespace sim
}  // namespace ground_node_localization
