#include "ground_node_localization/sim/renderer.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <deque>
#include <limits>
#include <random>
#include <stdexcept>

#include <opencv2/imgproc.hpp>

#include "ground_node_localization/sim/datamatrix.h"

namespace ground_node_localization {
namespace sim {

namespace {

constexpr double kTexelsPerPixel = 1.0;   // tile resolution relative to the image
constexpr double kMasterTexelM = 1e-4;    // sticker master resolution: 0.1 mm
constexpr double kStickerMarginM = 0.004; // floor margin around a sticker in its patch
constexpr double kWhiteAlbedo = 0.84;
constexpr double kInkAlbedo = 0.07;
constexpr std::size_t kStickerCacheSize = 48;
constexpr int kMapStep = 8;                // pixels between exactly computed remap coordinates
constexpr double kStickerPrefilter = 0.7;  // sticker area-average size, in tile texels
constexpr double kRadianceScale = 230.0;   // 8-bit tile value of radiance 1

inline std::uint32_t hash32(std::int64_t ix, std::int64_t iy, std::uint32_t key) {
  std::uint64_t h = static_cast<std::uint64_t>(ix) * 0x9E3779B185EBCA87ULL ^
                    static_cast<std::uint64_t>(iy) * 0xC2B2AE3D27D4EB4FULL ^ (static_cast<std::uint64_t>(key) << 17);
  h ^= h >> 33;
  h *= 0xff51afd7ed558ccdULL;
  h ^= h >> 33;
  h *= 0xc4ceb9fe1a85ec53ULL;
  h ^= h >> 33;
  return static_cast<std::uint32_t>(h);
}

// Lattice value in [-1, 1].
inline float latticeValue(std::int64_t ix, std::int64_t iy, std::uint32_t key) {
  return static_cast<float>(hash32(ix, iy, key) * (2.0 / 4294967295.0) - 1.0);
}

// Smooth value noise in [-1, 1] at lattice coordinates (u, v).
inline float valueNoise(double u, double v, std::uint32_t key) {
  const double fu = std::floor(u), fv = std::floor(v);
  const std::int64_t iu = static_cast<std::int64_t>(fu), iv = static_cast<std::int64_t>(fv);
  double du = u - fu, dv = v - fv;
  du = du * du * (3 - 2 * du);
  dv = dv * dv * (3 - 2 * dv);
  const float a = latticeValue(iu, iv, key), b = latticeValue(iu + 1, iv, key);
  const float c = latticeValue(iu, iv + 1, key), d = latticeValue(iu + 1, iv + 1, key);
  return static_cast<float>((a + (b - a) * du) * (1 - dv) + (c + (d - c) * du) * dv);
}

inline float smoothstep(float e0, float e1, float x) {
  const float t = std::min(1.0f, std::max(0.0f, (x - e0) / (e1 - e0)));
  return t * t * (3 - 2 * t);
}

// Fade of a detail of size g on a texel of footprint f: 1 when well resolved, 0 when aliased.
inline float detailWeight(float g, float f) { return std::min(1.0f, std::max(0.0f, (g - f) / (0.5f * g))); }

// 3x3 homography taking a unit-z ray (x, y, 1) of the camera to homogeneous floor (z = 0) points.
cv::Matx33d rayToFloor(const Pose& camera_in_map) {
  const cv::Matx33d& r = camera_in_map.R;
  const cv::Vec3d& c = camera_in_map.t;
  cv::Matx33d m;
  for (int j = 0; j < 3; ++j) {
    m(0, j) = c[0] * r(2, j) - c[2] * r(0, j);
    m(1, j) = c[1] * r(2, j) - c[2] * r(1, j);
    m(2, j) = r(2, j);
  }
  return m;
}

struct FloorHit {
  bool ok = false;
  cv::Vec2d xy;
};

FloorHit floorHit(const Pose& camera_in_map, const cv::Vec3d& ray_camera) {
  const cv::Vec3d d = camera_in_map.R * ray_camera;
  FloorHit hit;
  if (d[2] > -1e-6 || camera_in_map.t[2] <= 0) return hit;
  const double lambda = -camera_in_map.t[2] / d[2];
  hit.ok = true;
  hit.xy = {camera_in_map.t[0] + lambda * d[0], camera_in_map.t[1] + lambda * d[1]};
  return hit;
}

Pose nodePose(const GroundNode& n) { return Pose::fromXyzRpy(n.x, n.y, 0.0, 0.0, 0.0, n.yaw); }

}  // namespace

struct Renderer::StickerMaster {
  // CV_32FC2 (albedo, coverage), level k at kMasterTexelM * 2^k per texel (area averages).
  std::vector<cv::Mat> levels;
  double half_extent_m; // from the sticker centre to the patch edge
  long long printed_id = 0;  ///< the id in its codes (Warehouse::printedId)
  std::uint64_t last_used = 0;
};

double autoGain(const ImagingConditions& c) {
  const double electrons = kWhiteAlbedo * c.illuminance_lux * c.exposure_ms * c.electrons_per_lux_ms;
  return std::max(1.0, 186.0 * c.electrons_per_dn / std::max(electrons, 1e-6));
}

Renderer::Renderer(std::shared_ptr<const Warehouse> warehouse, const CameraIntrinsics& optics, const FloorStyle& style)
    : warehouse_(std::move(warehouse)), optics_(optics), style_(style) {
  if (!warehouse_) throw std::invalid_argument("Renderer: no warehouse");
  if (optics.width < 16 || optics.height < 16 || !(optics.fx > 0) || !(optics.fy > 0))
    throw std::invalid_argument("Renderer: bad camera intrinsics");
  const int coarse_w = (optics.width + 7) / kMapStep + 2, coarse_h = (optics.height + 7) / kMapStep + 2;
  coarse_ray_x_.create(coarse_h, coarse_w, CV_32F);
  coarse_ray_y_.create(coarse_h, coarse_w, CV_32F);
  for (int j = 0; j < coarse_h; ++j) {
    for (int i = 0; i < coarse_w; ++i) {
      const cv::Vec3d ray =
          optics.ray({kMapStep * (i - 1) + 0.5 * kMapStep - 0.5, kMapStep * (j - 1) + 0.5 * kMapStep - 0.5});
      coarse_ray_x_.at<float>(j, i) = static_cast<float>(ray[0]);
      coarse_ray_y_.at<float>(j, i) = static_cast<float>(ray[1]);
    }
  }
  vignette_.create(optics.height, optics.width, CV_32F);
  const double corner2 =
      0.25 * (static_cast<double>(optics.width) * optics.width + static_cast<double>(optics.height) * optics.height);
  for (int v = 0; v < optics.height; ++v) {
    float* vg = vignette_.ptr<float>(v);
    for (int u = 0; u < optics.width; ++u)
      vg[u] = static_cast<float>(((u - optics.cx) * (u - optics.cx) + (v - optics.cy) * (v - optics.cy)) / corner2);
  }
}

const Renderer::StickerMaster& Renderer::stickerMaster(long long id) const {
  const long long printed_id = warehouse_->printedId(id);
  auto found = sticker_cache_.find(id);
  if (found != sticker_cache_.end() && found->second->printed_id == printed_id) {
    found->second->last_used = ++sticker_clock_;
    return *found->second;
  }
  if (found != sticker_cache_.end()) sticker_cache_.erase(found);  // a misread planted since
  const NodeModel& model = warehouse_->model();
  auto master = std::make_shared<StickerMaster>();
  master->printed_id = printed_id;
  master->half_extent_m = 0.5 * model.sticker_size + kStickerMarginM;
  const int size = static_cast<int>(std::lround(2 * master->half_extent_m / kMasterTexelM));
  const auto toTexel = [&](double metres) { return static_cast<int>(std::lround(metres / kMasterTexelM)); };
  std::mt19937_64 rng(mixSeed(warehouse_->seed(), 0x571c, static_cast<std::uint64_t>(id)));
  std::uniform_real_distribution<double> uniform(0.0, 1.0);
  const double white = style_.sticker_wear ? kWhiteAlbedo - 0.08 * uniform(rng) : kWhiteAlbedo;
  const double ink = style_.sticker_wear ? kInkAlbedo + 0.04 * uniform(rng) : kInkAlbedo;

  cv::Mat albedo(size, size, CV_32F, cv::Scalar(0));
  cv::Mat coverage(size, size, CV_32F, cv::Scalar(0));
  // Master rows run from +y (top) to -y; columns from -x to +x. Texel (c, r) covers
  // [c, c+1) x [r, r+1) in texel units from the patch's top-left corner.
  const auto rectFromNode = [&](double x0, double y0, double x1, double y1) {
    const int c0 = toTexel(x0 + master->half_extent_m), c1 = toTexel(x1 + master->half_extent_m);
    const int r0 = toTexel(master->half_extent_m - y1), r1 = toTexel(master->half_extent_m - y0);
    return cv::Rect(c0, r0, c1 - c0, r1 - r0);
  };
  const double hs = 0.5 * model.sticker_size;
  const cv::Rect sticker = rectFromNode(-hs, -hs, hs, hs);
  albedo(sticker).setTo(white);
  coverage(sticker).setTo(1.0);
  if (style_.sticker_wear) {
    // Dirt: a smooth low-frequency darkening of the paper, worse at the edges.
    cv::Mat dirt(12, 12, CV_32F);
    for (int r = 0; r < 12; ++r)
      for (int c = 0; c < 12; ++c)
        dirt.at<float>(r, c) = 0.5f * (1 + latticeValue(c, r, static_cast<std::uint32_t>(id)));
    cv::resize(dirt, dirt, sticker.size(), 0, 0, cv::INTER_CUBIC);
    cv::Mat paper = albedo(sticker);
    for (int r = 0; r < paper.rows; ++r) {
      float* p = paper.ptr<float>(r);
      const float* d = dirt.ptr<float>(r);
      for (int c = 0; c < paper.cols; ++c) {
        const float edge = std::max(std::abs(2.0f * c / paper.cols - 1), std::abs(2.0f * r / paper.rows - 1));
        p[c] *= 1.0f - 0.10f * std::max(0.0f, d[c]) - 0.08f * smoothstep(0.8f, 1.0f, edge);
      }
    }
  }
  const double cs = 0.5 * model.cell_size;
  const double module = model.moduleSize();
  for (int cell = 0; cell < 9; ++cell) {
    const auto centre = model.cellCentre(cell);
    if (cell == 0) {
      albedo(rectFromNode(centre[0] - cs, centre[1] - cs, centre[0] + cs, centre[1] + cs)).setTo(ink);
      continue;
    }
    const std::vector<std::uint8_t> dark = encodeDataMatrix(model.payload(printed_id, cell), model.code_modules);
    for (int r = 0; r < model.code_modules; ++r) {
      for (int c = 0; c < model.code_modules; ++c) {
        if (!dark[r * model.code_modules + c]) continue;
        const double x0 = centre[0] - cs + c * module, y1 = centre[1] + cs - r * module;
        albedo(rectFromNode(x0, y1 - module, x0 + module, y1)).setTo(ink);
      }
    }
  }
  cv::Mat channels[] = {albedo, coverage};
  cv::Mat patch;
  cv::merge(channels, 2, patch);
  master->levels.push_back(patch);
  while (master->levels.back().cols >= 16) {
    cv::Mat half;
    const cv::Mat& finer = master->levels.back();
    cv::resize(finer, half, cv::Size(finer.cols / 2, finer.rows / 2), 0, 0, cv::INTER_AREA);
    master->levels.push_back(half);
  }
  if (sticker_cache_.size() >= kStickerCacheSize) {  // evict the least recently used
    auto oldest = sticker_cache_.begin();
    for (auto it = sticker_cache_.begin(); it != sticker_cache_.end(); ++it)
      if (it->second->last_used < oldest->second->last_used) oldest = it;
    sticker_cache_.erase(oldest);
  }
  master->last_used = ++sticker_clock_;
  sticker_cache_[id] = master;
  return *master;
}

std::vector<const GroundNode*> Renderer::candidateNodes(const Pose& mid) const {
  // Nodes near the floor footprint of the view.
  std::vector<cv::Vec2d> footprint;
  const double w = optics_.width - 1, h = optics_.height - 1;
  for (const cv::Vec2d& px : {cv::Vec2d(0, 0), cv::Vec2d(w, 0), cv::Vec2d(w, h), cv::Vec2d(0, h),
                              cv::Vec2d(0.5 * w, 0.5 * h), cv::Vec2d(0.5 * w, 0), cv::Vec2d(0.5 * w, h)}) {
    const FloorHit hit = floorHit(mid, optics_.ray(px));
    if (hit.ok) footprint.push_back(hit.xy);
  }
  if (footprint.empty()) return {};
  cv::Vec2d centre(0, 0);
  for (const cv::Vec2d& p : footprint) centre += p;
  centre *= 1.0 / footprint.size();
  double radius = 0;
  for (const cv::Vec2d& p : footprint) radius = std::max(radius, cv::norm(p - centre));
  // Rays close to the horizon reach far; nothing there is a whole node, so bound the search.
  radius = std::min(radius, 12.0) + warehouse_->model().sticker_size;
  return warehouse_->trueMap().withinRadius(centre[0], centre[1], radius);
}

std::vector<NodeCells> Renderer::cellsInView(const ExposurePath& path,
                                             const std::vector<FloorOccluder>& occluders) const {
  const Pose mid = path(0.5);
  const Pose map_in_camera = mid.inverse();
  const NodeModel& model = warehouse_->model();
  const double w = optics_.width - 1, h = optics_.height - 1, cs = 0.5 * model.cell_size;
  // The same image bounds as nodesInView's "whole": the pixel area, half a pixel beyond the centres.
  const auto inside = [&](const cv::Vec2d& p) {
    return p[0] >= -0.5 && p[1] >= -0.5 && p[0] <= w + 0.5 && p[1] <= h + 0.5;
  };
  std::vector<NodeCells> out;
  for (const GroundNode* n : candidateNodes(mid)) {
    const Pose node_in_map = nodePose(*n);
    const Pose node_in_camera = map_in_camera * node_in_map;
    const auto project = [&](double x, double y, cv::Vec2d* px) {
      return optics_.project(node_in_camera.apply({x, y, 0.0}), px);
    };
    NodeCells cells;
    cells.id = n->id;
    bool any_centre = false;
    for (int cell = 0; cell < 9; ++cell) {
      const auto c = model.cellCentre(cell);
      cv::Vec2d px;
      any_centre |= project(c[0], c[1], &px) && inside(px);
      const double corners[4][2] = {{-cs, -cs}, {cs, -cs}, {cs, cs}, {-cs, cs}};
      bool whole = true;
      std::array<std::array<double, 2>, 4> quad;  // the code's corners in the map
      for (int k = 0; k < 4; ++k) {
        const double x = c[0] + corners[k][0], y = c[1] + corners[k][1];
        whole &= project(x, y, &px) && inside(px);
        const cv::Vec3d m = node_in_map.apply({x, y, 0.0});
        quad[k] = {m[0], m[1]};
      }
      if (!whole) continue;
      cells.in_view_mask |= static_cast<std::uint16_t>(1u << cell);
      bool hidden = false;
      for (const FloorOccluder& o : occluders) hidden = hidden || o.covers(quad);
      if (!hidden) cells.visible_mask |= static_cast<std::uint16_t>(1u << cell);
    }
    if (!any_centre) continue;
    cells.distance_m = cv::norm(node_in_camera.t);
    out.push_back(cells);
  }
  std::sort(out.begin(), out.end(), [](const NodeCells& a, const NodeCells& b) { return a.distance_m < b.distance_m; });
  return out;
}

std::vector<NodeInView> Renderer::nodesInView(const ExposurePath& path) const {
  const Pose mid = path(0.5);
  const Pose map_in_camera = mid.inverse();
  std::vector<NodeInView> out;
  const double w = optics_.width - 1, h = optics_.height - 1;
  const NodeModel& model = warehouse_->model();
  const double hs = 0.5 * model.sticker_size, cs = 0.5 * model.cell_size;
  const auto inside = [&](const cv::Vec2d& p) {
    return p[0] >= -0.5 && p[1] >= -0.5 && p[0] <= w + 0.5 && p[1] <= h + 0.5;
  };
  for (const GroundNode* n : candidateNodes(mid)) {
    const Pose node_in_map = nodePose(*n);
    const Pose node_in_camera = map_in_camera * node_in_map;
    const auto project = [&](double x, double y, cv::Vec2d* px) {
      return optics_.project(node_in_camera.apply({x, y, 0.0}), px);
    };
    NodeInView view;
    view.id = n->id;
    view.shown_id = warehouse_->printedId(n->id);
    const double corners[4][2] = {{-hs, -hs}, {hs, -hs}, {hs, hs}, {-hs, hs}};
    bool in_front = true, any_inside = false, all_inside = true;
    for (int k = 0; k < 4; ++k) {
      in_front &= project(corners[k][0], corners[k][1], &view.sticker_corners[k]);
      const bool in = inside(view.sticker_corners[k]);
      any_inside |= in;
      all_inside &= in;
    }
    if (!in_front || !project(0, 0, &view.centre)) continue;
    any_inside |= inside(view.centre);
    if (!any_inside) continue;
    view.whole = all_inside;
    for (int cell = 0; cell < 9; ++cell) {
      const auto c = model.cellCentre(cell);
      project(c[0], c[1], &view.cell_centres[cell]);
    }
    double side_sum = 0;
    for (int cell = 1; cell < 9; ++cell) {
      const auto c = model.cellCentre(cell);
      cv::Vec2d q[4];
      project(c[0] - cs, c[1] - cs, &q[0]);
      project(c[0] + cs, c[1] - cs, &q[1]);
      project(c[0] + cs, c[1] + cs, &q[2]);
      project(c[0] - cs, c[1] + cs, &q[3]);
      for (int k = 0; k < 4; ++k) side_sum += cv::norm(q[(k + 1) % 4] - q[k]);
    }
    view.code_px = side_sum / 32.0;
    cv::Vec2d x_axis;
    project(0.01, 0.0, &x_axis);
    const double angle = std::atan2(-(x_axis[1] - view.centre[1]), x_axis[0] - view.centre[0]);
    view.rotation = static_cast<int>(std::lround(angle / (M_PI / 2))) & 3;
    // Blur: path length of the node centre over the exposure, finely sampled.
    constexpr int kBlurSamples = 16;
    cv::Vec2d previous;
    for (int s = 0; s <= kBlurSamples; ++s) {
      cv::Vec2d px;
      if (!optics_.project(path(static_cast<double>(s) / kBlurSamples).inverse().apply({n->x, n->y, 0.0}), &px))
        break;
      if (s > 0) view.blur_px += cv::norm(px - previous);
      previous = px;
    }
    view.distance_m = cv::norm(node_in_camera.t);
    view.camera_in_node = node_in_map.inverse() * mid;
    out.push_back(view);
  }
  std::sort(out.begin(), out.end(),
            [](const NodeInView& a, const NodeInView& b) { return a.distance_m < b.distance_m; });
  return out;
}

// The per-frame texture tile, in the undistorted image plane of the mid-exposure pose:
// texel (a, b) <-> normalized ray ((a - a0) / s, (b - b0) / s, 1).
struct Renderer::Tile {
  int width = 0, height = 0;  // multiples of 4
  cv::Matx33d texel_to_floor; // (a, b, 1) -> homogeneous floor point
  double origin_x = 0, origin_y = 0;  // world_x/world_y are relative to this, metres
  cv::Mat world_x, world_y;   // CV_32F
  cv::Mat footprint;          // CV_32F, metres per texel (largest axis); +inf where no floor
  cv::Mat albedo;             // CV_32F
  cv::Mat illumination;       // CV_32F
  double x_min = 0, x_max = 0, y_min = 0, y_max = 0;  // world bounding box of the valid texels
};

namespace {

// Floor point and footprint of texel (a, b) under homography h; false when the ray misses.
inline bool texelOnFloor(const cv::Matx33d& h, double a, double b, double* x, double* y, double* f_max,
                         double* f_geo) {
  const double w = h(2, 0) * a + h(2, 1) * b + h(2, 2);
  if (w > -1e-12) return false;
  *x = (h(0, 0) * a + h(0, 1) * b + h(0, 2)) / w;
  *y = (h(1, 0) * a + h(1, 1) * b + h(1, 2)) / w;
  const double xa = (h(0, 0) - *x * h(2, 0)) / w, xb = (h(0, 1) - *x * h(2, 1)) / w;
  const double ya = (h(1, 0) - *y * h(2, 0)) / w, yb = (h(1, 1) - *y * h(2, 1)) / w;
  *f_max = std::sqrt(std::max(xa * xa + ya * ya, xb * xb + yb * yb));
  if (f_geo) *f_geo = std::sqrt(std::abs(xa * yb - xb * ya));
  return true;
}

// Texels (rows, columns, inclusive) of a width x height tile around a floor rectangle: from the world point (x, y) along
// the unit axis (ux, uy) from `along_min` to `along_max` metres, +/- `across` metres beside it,
// plus 2 texels. The whole tile when a corner is behind the camera (the box would be meaningless);
// false when the rectangle lies wholly outside the tile.
struct TexelRange {
  int row0 = 0, row1 = 0, col0 = 0, col1 = 0;
};
bool texelRangeOf(int width, int height, const cv::Matx33d& texel_to_floor, const cv::Matx33d& floor_to_texel, double x,
                  double y, double ux, double uy, double along_min, double along_max, double across_half,
                  TexelRange* range) {
  range->row0 = 0, range->row1 = height - 1, range->col0 = 0, range->col1 = width - 1;
  double a0 = 1e30, a1 = -1e30, b0 = 1e30, b1 = -1e30;
  bool in_front = true;
  for (int corner = 0; corner < 4; ++corner) {
    const double along = (corner & 1) ? along_max : along_min, across = (corner & 2) ? across_half : -across_half;
    const cv::Vec3d h = floor_to_texel * cv::Vec3d(x + ux * along - uy * across, y + uy * along + ux * across, 1.0);
    const cv::Vec3d back = texel_to_floor * cv::Vec3d(h[0] / h[2], h[1] / h[2], 1.0);
    if (std::abs(h[2]) < 1e-12 || back[2] > -1e-12) in_front = false;
    a0 = std::min(a0, h[0] / h[2]), a1 = std::max(a1, h[0] / h[2]);
    b0 = std::min(b0, h[1] / h[2]), b1 = std::max(b1, h[1] / h[2]);
  }
  if (!in_front) return true;
  if (a1 < 0 || b1 < 0 || a0 > width || b0 > height) return false;
  range->col0 = std::max(0, static_cast<int>(a0) - 2), range->col1 = std::min(width - 1, static_cast<int>(a1) + 2);
  range->row0 = std::max(0, static_cast<int>(b0) - 2), range->row1 = std::min(height - 1, static_cast<int>(b1) + 2);
  return true;
}

// cv::remap's fixed-point maps (CV_16SC2 integer part, CV_16UC1 1/32 fractions) for every pixel,
// bilinear between exact coordinates at pixels (8 i + 3.5, 8 j + 3.5), i, j from -1.
void fixedPointMaps(const cv::Mat& coarse_x, const cv::Mat& coarse_y, int width, int height, cv::Mat* xy,
                    cv::Mat* fraction) {
  xy->create(height, width, CV_16SC2);
  fraction->create(height, width, CV_16UC1);
  constexpr float kInvStep = 1.0f / kMapStep;
  constexpr int kTab = cv::INTER_TAB_SIZE;
  // Column weights are the same on every row.
  std::vector<int> column(width);
  std::vector<float> column_fraction(width);
  for (int u = 0; u < width; ++u) {
    const float gu = (u + 0.5f) * kInvStep + 0.5f;  // coarse column coordinate (column 0 is i = -1)
    column[u] = static_cast<int>(gu);
    column_fraction[u] = gu - column[u];
  }
  std::vector<float> row_x(coarse_x.cols), row_y(coarse_x.cols);
  for (int v = 0; v < height; ++v) {
    const float gv = (v + 0.5f) * kInvStep + 0.5f;
    const int j = static_cast<int>(gv);
    const float fv = gv - j;
    const float* x0 = coarse_x.ptr<float>(j);
    const float* x1 = coarse_x.ptr<float>(j + 1);
    const float* y0 = coarse_y.ptr<float>(j);
    const float* y1 = coarse_y.ptr<float>(j + 1);
    for (int i = 0; i < coarse_x.cols; ++i) {
      row_x[i] = (x0[i] + (x1[i] - x0[i]) * fv) * kTab;
      row_y[i] = (y0[i] + (y1[i] - y0[i]) * fv) * kTab;
    }
    short* out_xy = xy->ptr<short>(v);
    unsigned short* out_fraction = fraction->ptr<unsigned short>(v);
    for (int u = 0; u < width; ++u) {
      const int i = column[u];
      const float fu = column_fraction[u];
      const int ix = cvRound(row_x[i] + (row_x[i + 1] - row_x[i]) * fu);
      const int iy = cvRound(row_y[i] + (row_y[i + 1] - row_y[i]) * fu);
      out_xy[2 * u] = static_cast<short>(ix >> cv::INTER_BITS);
      out_xy[2 * u + 1] = static_cast<short>(iy >> cv::INTER_BITS);
      out_fraction[u] = static_cast<unsigned short>((iy & (kTab - 1)) * kTab + (ix & (kTab - 1)));
    }
  }
}

}  // namespace

void Renderer::paintFloor(Tile* tile) const {
  const std::uint32_t key = static_cast<std::uint32_t>(mixSeed(warehouse_->seed(), 0xf100));
  const int cw = tile->width / 4, ch = tile->height / 4;
  cv::Mat coarse(ch, cw, CV_32F), coarse_light(ch, cw, CV_32F, cv::Scalar(1.0));
  const FloorStyle& st = style_;
  const auto& aisle_xs = warehouse_->aisleXs();
  const auto& aisle_ys = warehouse_->aisleYs();
  const double aisle_hw = warehouse_->options().aisle_half_width_m;
  const bool shadows = st.shadows;
  for (int j = 0; j < ch; ++j) {
    float* out = coarse.ptr<float>(j);
    float* light = coarse_light.ptr<float>(j);
    for (int i = 0; i < cw; ++i) {
      double x, y, f;
      if (!texelOnFloor(tile->texel_to_floor, 4 * i + 1.5, 4 * j + 1.5, &x, &y, &f, nullptr)) {
        out[i] = 0.1f;
        light[i] = 1.0f;
        continue;
      }
      const float fc = static_cast<float>(4 * f);  // footprint of a coarse sample
      float a = static_cast<float>(st.base_albedo);
      if (st.concrete) {
        const double scales[] = {1.6, 0.4, 0.1, 0.025, 0.008};
        const float amps[] = {0.05f, 0.04f, 0.035f, 0.03f, 0.035f};
        for (int o = 0; o < 5; ++o)
          a += amps[o] * detailWeight(static_cast<float>(scales[o]), fc) *
               valueNoise(x / scales[o], y / scales[o], key + o);
      }
      if (st.stains) {
        // Broad damp patches and smaller oil spots with ragged edges.
        const float ragged = 0.25f * valueNoise(x / 0.03, y / 0.03, key + 15);
        a -= 0.08f * smoothstep(0.3f, 0.8f, valueNoise(x / 0.45, y / 0.45, key + 10) + 0.5f * ragged);
        a -= 0.12f * detailWeight(0.05f, fc) *
             smoothstep(0.5f, 0.8f, valueNoise(x / 0.11, y / 0.11, key + 11) + ragged);
      }
      if (st.tyre_marks) {
        // Rubber streaks along the aisles, inside the driving lanes.
        for (double ay : aisle_ys) {
          if (std::abs(y - ay) > aisle_hw) continue;
          a -= 0.09f * detailWeight(0.03f, fc) * smoothstep(0.45f, 0.8f, valueNoise(x / 1.7, y / 0.028, key + 12));
        }
        for (double ax : aisle_xs) {
          if (std::abs(x - ax) > aisle_hw) continue;
          a -= 0.09f * detailWeight(0.03f, fc) * smoothstep(0.45f, 0.8f, valueNoise(x / 0.028, y / 1.7, key + 13));
        }
      }
      if (st.dust) a += 0.05f * smoothstep(0.2f, 0.8f, valueNoise(x / 0.22, y / 0.22, key + 14));
      out[i] = a;
      if (shadows && i % 4 == 0 && j % 4 == 0) light[i] = static_cast<float>(warehouse_->illumination(x, y));
    }
  }
  // Illumination is smooth: the exact value on every 4th coarse row/column, then interpolated.
  if (shadows) {
    cv::Mat sparse(ch / 4 + 1, cw / 4 + 1, CV_32F);
    for (int j = 0; j < sparse.rows; ++j)
      for (int i = 0; i < sparse.cols; ++i)
        sparse.at<float>(j, i) = coarse_light.at<float>(std::min(4 * j, ch - 1), std::min(4 * i, cw - 1));
    cv::resize(sparse, coarse_light, cv::Size(cw, ch), 0, 0, cv::INTER_LINEAR);
  }
  cv::resize(coarse, tile->albedo, cv::Size(tile->width, tile->height), 0, 0, cv::INTER_LINEAR);
  cv::resize(coarse_light, tile->illumination, cv::Size(tile->width, tile->height), 0, 0, cv::INTER_LINEAR);

  // Fine concrete detail (aggregate, pores, grain) on lattices covering only where it resolves.
  if (st.concrete) {
    constexpr int kFine = 2;
    const float scales[kFine] = {0.0018f, 0.0008f};
    const float amps[kFine] = {0.045f, 0.035f};
    struct Lattice {
      cv::Mat values;
      double off_x = 0, off_y = 0;
      bool used = false;
    } lattices[kFine];
    for (int o = 0; o < kFine; ++o) {
      const float g = scales[o];
      double x0 = std::numeric_limits<double>::max(), x1 = -x0, y0 = x0, y1 = -x0;
      for (int b = 0; b < tile->height; b += 4) {
        const float* fp = tile->footprint.ptr<float>(b);
        const float* wx = tile->world_x.ptr<float>(b);
        const float* wy = tile->world_y.ptr<float>(b);
        for (int a = 0; a < tile->width; a += 4) {
          if (!(fp[a] < g)) continue;
          x0 = std::min(x0, static_cast<double>(wx[a])), x1 = std::max(x1, static_cast<double>(wx[a]));
          y0 = std::min(y0, static_cast<double>(wy[a])), y1 = std::max(y1, static_cast<double>(wy[a]));
        }
      }
      if (x0 > x1) continue;
      // Lattice in absolute world cells, so a spot looks the same in every frame.
      const std::int64_t ix0 = static_cast<std::int64_t>(std::floor((x0 + tile->origin_x) / g)) - 2;
      const std::int64_t iy0 = static_cast<std::int64_t>(std::floor((y0 + tile->origin_y) / g)) - 2;
      const int nx = static_cast<int>((x1 - x0) / g) + 6, ny = static_cast<int>((y1 - y0) / g) + 6;
      if (static_cast<double>(nx) * ny > 2.5e7) continue;
      Lattice& lattice = lattices[o];
      // int8 values: a quarter of the memory traffic of floats, same look.
      lattice.values.create(ny, nx, CV_8S);
      for (int j = 0; j < ny; ++j) {
        std::int8_t* l = lattice.values.ptr<std::int8_t>(j);
        for (int i = 0; i < nx; ++i) l[i] = static_cast<std::int8_t>(hash32(ix0 + i, iy0 + j, key + 20 + o) >> 24);
      }
      // Texel -> lattice coordinates: (origin + world) / g - i0, split so floats stay small.
      lattice.off_x = (tile->origin_x - ix0 * static_cast<double>(g)) / g;
      lattice.off_y = (tile->origin_y - iy0 * static_cast<double>(g)) / g;
      lattice.used = true;
    }
    for (int b = 0; b < tile->height; ++b) {
      const float* fp = tile->footprint.ptr<float>(b);
      const float* wx = tile->world_x.ptr<float>(b);
      const float* wy = tile->world_y.ptr<float>(b);
      float* al = tile->albedo.ptr<float>(b);
      for (int o = 0; o < kFine; ++o) {
        const Lattice& lattice = lattices[o];
        if (!lattice.used) continue;
        const float g = scales[o], inv_g = 1.0f / g, amp = amps[o] / 128.0f;
        const float off_x = static_cast<float>(lattice.off_x), off_y = static_cast<float>(lattice.off_y);
        const int nx = lattice.values.cols, ny = lattice.values.rows;
        const std::int8_t* values = lattice.values.ptr<std::int8_t>(0);
        for (int a = 0; a < tile->width; ++a) {
          const float weight = detailWeight(g, fp[a]);
          if (weight <= 0) continue;
          const float u = wx[a] * inv_g + off_x, v = wy[a] * inv_g + off_y;
          const int iu = static_cast<int>(u), iv = static_cast<int>(v);
          if (iu < 0 || iv < 0 || iu + 1 >= nx || iv + 1 >= ny) continue;
          const float du = u - iu, dv = v - iv;
          const std::int8_t* l0 = values + static_cast<std::size_t>(iv) * nx + iu;
          const std::int8_t* l1 = l0 + nx;
          const float top = l0[0] + (l0[1] - l0[0]) * du, bottom = l1[0] + (l1[1] - l1[0]) * du;
          al[a] += amp * weight * (top + (bottom - top) * dv);
        }
      }
    }
  }

  // Painted lane lines, anti-aliased by their coverage of each texel.
  if (st.lines) {
    for (const PaintedLine& line : warehouse_->lines()) {
      const double hw = 0.5 * line.width_m;
      const double lx0 = line.x0 - tile->origin_x, ly0 = line.y0 - tile->origin_y;
      const double lx1 = line.x1 - tile->origin_x, ly1 = line.y1 - tile->origin_y;
      if (std::max(lx0, lx1) + hw < tile->x_min || std::min(lx0, lx1) - hw > tile->x_max ||
          std::max(ly0, ly1) + hw < tile->y_min || std::min(ly0, ly1) - hw > tile->y_max)
        continue;
      const double dx = lx1 - lx0, dy = ly1 - ly0, length2 = dx * dx + dy * dy;
      // Only the texels around the line's footprint: its corners (plus a margin) in the tile.
      const double length = std::sqrt(length2), reach = hw + 0.03;
      TexelRange range;
      if (!texelRangeOf(tile->width, tile->height, tile->texel_to_floor, tile->texel_to_floor.inv(), line.x0, line.y0, dx / length, dy / length, -reach,
                        length + reach, reach, &range))
        continue;
      const int row0 = range.row0, row1 = range.row1, col0 = range.col0, col1 = range.col1;
      for (int b = row0; b <= row1; ++b) {
        const float* fp = tile->footprint.ptr<float>(b);
        const float* wx = tile->world_x.ptr<float>(b);
        const float* wy = tile->world_y.ptr<float>(b);
        float* al = tile->albedo.ptr<float>(b);
        for (int a = col0; a <= col1; ++a) {
          if (!std::isfinite(fp[a])) continue;
          const double px = wx[a] - lx0, py = wy[a] - ly0;
          const double t = std::min(1.0, std::max(0.0, (px * dx + py * dy) / length2));
          const double ex = px - t * dx, ey = py - t * dy, reach = hw + 2 * fp[a];
          if (ex * ex + ey * ey > reach * reach) continue;
          const double distance = std::sqrt(ex * ex + ey * ey);
          const float cover = std::min(1.0f, std::max(0.0f, static_cast<float>((hw - distance) / fp[a] + 0.5)));
          const float wear = 0.6f + 0.4f * al[a] / static_cast<float>(st.base_albedo);  // dirt shows through
          const float paint = static_cast<float>(line.albedo) * wear;
          al[a] += cover * (paint - al[a]);
        }
      }
    }
  }
}

void Renderer::paintStickers(Tile* tile) const {
  const NodeModel& model = warehouse_->model();
  const double cx = 0.5 * (tile->x_min + tile->x_max) + tile->origin_x;
  const double cy = 0.5 * (tile->y_min + tile->y_max) + tile->origin_y;
  const double radius = 0.5 * std::hypot(tile->x_max - tile->x_min, tile->y_max - tile->y_min) + model.sticker_size;
  const cv::Matx33d floor_to_texel = tile->texel_to_floor.inv();
  for (const GroundNode* node : warehouse_->trueMap().withinRadius(cx, cy, radius)) {
    const StickerMaster& master = stickerMaster(node->id);
    const double he = master.half_extent_m;
    const double c = std::cos(node->yaw), s = std::sin(node->yaw);
    // Texel bounding box of the patch.
    double a0 = 1e30, a1 = -1e30, b0 = 1e30, b1 = -1e30;
    bool ok = true;
    const double corners[4][2] = {{-he, -he}, {he, -he}, {he, he}, {-he, he}};
    for (const auto& corner : corners) {
      const double wx = node->x + c * corner[0] - s * corner[1], wy = node->y + s * corner[0] + c * corner[1];
      const cv::Vec3d h = floor_to_texel * cv::Vec3d(wx, wy, 1.0);
      if (std::abs(h[2]) < 1e-12) ok = false;
      // Points on the floor map to texels with a consistent sign of h[2]; one behind the camera
      // flips it: then the sticker is not in view of this tile.
      const cv::Vec3d back = tile->texel_to_floor * cv::Vec3d(h[0] / h[2], h[1] / h[2], 1.0);
      if (back[2] > -1e-12) ok = false;
      a0 = std::min(a0, h[0] / h[2]), a1 = std::max(a1, h[0] / h[2]);
      b0 = std::min(b0, h[1] / h[2]), b1 = std::max(b1, h[1] / h[2]);
    }
    if (!ok) continue;
    const int ia0 = std::max(0, static_cast<int>(std::floor(a0)) - 1);
    const int ia1 = std::min(tile->width - 1, static_cast<int>(std::ceil(a1)) + 1);
    const int ib0 = std::max(0, static_cast<int>(std::floor(b0)) - 1);
    const int ib1 = std::min(tile->height - 1, static_cast<int>(std::ceil(b1)) + 1);
    if (ia0 > ia1 || ib0 > ib1) continue;
    // Pre-filter the master to the local texel footprint (area average = anti-aliasing).
    const cv::Vec3d hc = floor_to_texel * cv::Vec3d(node->x, node->y, 1.0);
    double x, y, f_max, f_geo;
    if (!texelOnFloor(tile->texel_to_floor, hc[0] / hc[2], hc[1] / hc[2], &x, &y, &f_max, &f_geo)) continue;
    cv::Mat patch = master.levels.front();
    double texel = 2 * he / patch.cols;
    // The tile's bilinear sampling and the remap add about a texel of blur themselves, so the
    // area average covers a bit less than a texel. It is taken from the finest pyramid level
    // that is still at least 3x finer (as good as from the master, much cheaper).
    const double prefilter = kStickerPrefilter * f_geo;
    if (prefilter > 1.2 * texel) {
      std::size_t level = 0;
      while (level + 1 < master.levels.size() && 2 * he / master.levels[level + 1].cols * 3 <= prefilter) ++level;
      const int size = std::max(4, static_cast<int>(std::lround(2 * he / prefilter)));
      cv::resize(master.levels[level], patch, cv::Size(size, size), 0, 0, cv::INTER_AREA);
      texel = 2 * he / size;
    }
    const int n = patch.cols;
    for (int b = ib0; b <= ib1; ++b) {
      const float* wx = tile->world_x.ptr<float>(b);
      const float* wy = tile->world_y.ptr<float>(b);
      const float* fp = tile->footprint.ptr<float>(b);
      float* al = tile->albedo.ptr<float>(b);
      for (int a = ia0; a <= ia1; ++a) {
        if (!std::isfinite(fp[a])) continue;
        const double dx = wx[a] + tile->origin_x - node->x, dy = wy[a] + tile->origin_y - node->y;
        const double nx = c * dx + s * dy, ny = -s * dx + c * dy;  // node frame
        const double pu = (nx + he) / texel - 0.5, pv = (he - ny) / texel - 0.5;
        if (pu < 0 || pv < 0 || pu >= n - 1 || pv >= n - 1) continue;
        const int iu = static_cast<int>(pu), iv = static_cast<int>(pv);
        const float du = static_cast<float>(pu - iu), dv = static_cast<float>(pv - iv);
        const cv::Vec2f* r0 = patch.ptr<cv::Vec2f>(iv) + iu;
        const cv::Vec2f* r1 = patch.ptr<cv::Vec2f>(iv + 1) + iu;
        const cv::Vec2f v = (r0[0] * (1 - du) + r0[1] * du) * (1 - dv) + (r1[0] * (1 - du) + r1[1] * du) * dv;
        // Premultiplied: the patch's albedo is zero off the sticker.
        al[a] = al[a] * (1 - v[1]) + v[0];
      }
    }
  }
}

void Renderer::paintOccluders(Tile* tile, const std::vector<FloorOccluder>& occluders) const {
  const cv::Matx33d floor_to_texel = tile->texel_to_floor.inv();
  for (const FloorOccluder& o : occluders) {
    const double ox = o.x - tile->origin_x, oy = o.y - tile->origin_y;
    const double extent = std::hypot(o.half_length_m, o.half_width_m) + o.corner_radius_m;
    if (ox + extent < tile->x_min || ox - extent > tile->x_max || oy + extent < tile->y_min ||
        oy - extent > tile->y_max)
      continue;
    const double c = std::cos(o.yaw), s = std::sin(o.yaw);
    // Only the texels around its footprint (as for the lane lines): its box plus a margin.
    const double reach_l = o.half_length_m + o.corner_radius_m + 0.01;
    const double reach_w = o.half_width_m + o.corner_radius_m + 0.01;
    TexelRange range;
    if (!texelRangeOf(tile->width, tile->height, tile->texel_to_floor, floor_to_texel, o.x, o.y, c, s, -reach_l, reach_l,
                      reach_w, &range))
      continue;
    const int row0 = range.row0, row1 = range.row1, col0 = range.col0, col1 = range.col1;
    const bool shoe = o.kind == FloorOccluder::Kind::kShoe;
    const std::uint32_t key = o.texture_key;
    constexpr double kBoardPitchM = 0.145, kBoardGapM = 0.03;  // a pallet's deck boards and the gaps between
    for (int b = row0; b <= row1; ++b) {
      const float* fp = tile->footprint.ptr<float>(b);
      const float* wx = tile->world_x.ptr<float>(b);
      const float* wy = tile->world_y.ptr<float>(b);
      float* al = tile->albedo.ptr<float>(b);
      for (int a = col0; a <= col1; ++a) {
        if (!std::isfinite(fp[a])) continue;
        const double dx = wx[a] - ox, dy = wy[a] - oy;
        const double lx = c * dx + s * dy, ly = -s * dx + c * dy;  // the occluder's own frame
        const double qx = std::abs(lx) - o.half_length_m, qy = std::abs(ly) - o.half_width_m;
        const double sd = std::hypot(std::max(qx, 0.0), std::max(qy, 0.0)) + std::min(std::max(qx, qy), 0.0) -
                          o.corner_radius_m;
        // Anti-aliased by its coverage of the texel (as the lines); nothing beyond half a texel.
        const float cover = std::min(1.0f, std::max(0.0f, static_cast<float>(0.5 - sd / fp[a])));
        if (cover <= 0) continue;
        const float f = fp[a];
        float value = static_cast<float>(o.albedo);
        if (shoe) {
          // Rubber: a fine tread, creases of the upper, a lighter sole rim along the outline.
          value *= 1.0f + 0.35f * detailWeight(0.006f, f) * valueNoise(lx / 0.006, ly / 0.006, key) +
                   0.25f * valueNoise(lx / 0.04, ly / 0.03, key + 1);
          value += 0.10f * smoothstep(-0.012f, -0.006f, static_cast<float>(sd));
        } else {
          // Wood: grain along the long axis, knots, the darker sawn edge.
          value *= 1.0f + 0.18f * valueNoise(lx / 0.25, ly / 0.02, key) +
                   0.12f * detailWeight(0.003f, f) * valueNoise(lx / 0.05, ly / 0.0015, key + 1) -
                   0.25f * smoothstep(0.55f, 0.9f, valueNoise(lx / 0.03, ly / 0.03, key + 2));
          value *= 1.0f - 0.3f * smoothstep(-0.008f, -0.003f, static_cast<float>(sd));
          if (o.boards) {
            // Gaps between deck boards: the shaded floor under the pallet shows through.
            const double gap = std::abs(std::remainder(ly + o.half_width_m - 0.5 * kBoardGapM, kBoardPitchM)) -
                               0.5 * kBoardGapM;
            value *= 1.0f - 0.7f * std::min(1.0f, std::max(0.0f, static_cast<float>(0.5 - gap / f)));
          }
        }
        al[a] += cover * (std::max(0.01f, value) - al[a]);
      }
    }
  }
}

RenderedFrame Renderer::render(const ExposurePath& path, const ImagingConditions& conditions,
                               std::uint64_t frame_seed) const {
  return render(path, conditions, frame_seed, {});
}

RenderedFrame Renderer::render(const ExposurePath& path, const ImagingConditions& conditions,
                               std::uint64_t frame_seed, const std::vector<FloorOccluder>& occluders) const {
  RenderedFrame frame;
  auto stage_start = std::chrono::steady_clock::now();
  const auto stage = [&](const char* name) {
    const auto now = std::chrono::steady_clock::now();
    frame.stage_ms.emplace_back(name, std::chrono::duration<double, std::milli>(now - stage_start).count());
    stage_start = now;
  };
  const Pose mid = path(0.5);
  const int width = optics_.width, height = optics_.height;

  // Sub-exposures: enough that neighbouring poses move the image by at most about a step.
  double travel = 0;
  {
    const cv::Vec2d probes[] = {{0.1 * width, 0.1 * height}, {0.9 * width, 0.1 * height}, {0.5 * width, 0.5 * height},
                                {0.1 * width, 0.9 * height}, {0.9 * width, 0.9 * height}};
    constexpr int kSteps = 8;
    std::vector<Pose> samples;
    for (int s = 0; s <= kSteps; ++s) samples.push_back(path(static_cast<double>(s) / kSteps).inverse());
    for (const cv::Vec2d& probe : probes) {
      const FloorHit hit = floorHit(mid, optics_.ray(probe));
      if (!hit.ok) continue;
      double length = 0;
      cv::Vec2d previous;
      for (int s = 0; s <= kSteps; ++s) {
        cv::Vec2d px;
        if (!optics_.project(samples[s].apply({hit.xy[0], hit.xy[1], 0.0}), &px)) break;
        if (s > 0) length += cv::norm(px - previous);
        previous = px;
      }
      travel = std::max(travel, length);
    }
  }
  const int wanted_subs = 1 + static_cast<int>(std::ceil(travel / conditions.sub_exposure_step_px));
  const int sub_count = travel < 0.3 ? 1 : std::min(std::max(1, conditions.max_sub_exposures), wanted_subs);
  frame.sub_exposures = sub_count;
  std::vector<Pose> poses;
  for (int k = 0; k < sub_count; ++k) poses.push_back(sub_count == 1 ? mid : path((k + 0.5) / sub_count));

  // Tile extent: the mid-pose normalized plane covering every sub-pose's view.
  const cv::Matx33d mid_floor = rayToFloor(mid);
  const cv::Matx33d floor_to_mid = mid_floor.inv();
  double nx0 = 1e30, nx1 = -1e30, ny0 = 1e30, ny1 = -1e30;
  for (const Pose& pose : poses) {
    const cv::Matx33d to_mid = floor_to_mid * rayToFloor(pose);
    for (int e = 0; e <= 64; ++e) {
      const double f = e / 64.0;
      for (const cv::Vec2d& px : {cv::Vec2d(f * (width - 1), 0), cv::Vec2d(f * (width - 1), height - 1),
                                  cv::Vec2d(0, f * (height - 1)), cv::Vec2d(width - 1, f * (height - 1))}) {
        const cv::Vec3d ray = optics_.ray(px);
        if ((pose.R * ray)[2] > -1e-9) continue;
        const cv::Vec3d m = to_mid * ray;
        if (std::abs(m[2]) < 1e-12) continue;
        nx0 = std::min(nx0, m[0] / m[2]), nx1 = std::max(nx1, m[0] / m[2]);
        ny0 = std::min(ny0, m[1] / m[2]), ny1 = std::max(ny1, m[1] / m[2]);
      }
    }
  }
  // A blurred frame can sweep far; never let the tile exceed 4x the image.
  const double half_w = 0.5 * width / optics_.fx, half_h = 0.5 * height / optics_.fy;
  nx0 = std::max(nx0, -3 * half_w), nx1 = std::min(nx1, 3 * half_w);
  ny0 = std::max(ny0, -3 * half_h), ny1 = std::min(ny1, 3 * half_h);

  Tile tile;
  const double scale = kTexelsPerPixel * optics_.fx;
  if (nx0 < nx1 && ny0 < ny1) {
    tile.width = 4 * (static_cast<int>(std::ceil((nx1 - nx0) * scale / 4)) + 2);
    tile.height = 4 * (static_cast<int>(std::ceil((ny1 - ny0) * scale / 4)) + 2);
  } else {
    tile.width = tile.height = 8;
    nx0 = ny0 = 0;
  }
  const double a0 = -nx0 * scale + 4, b0 = -ny0 * scale + 4;
  const cv::Matx33d texel_to_ray(1 / scale, 0, -a0 / scale, 0, 1 / scale, -b0 / scale, 0, 0, 1);
  tile.texel_to_floor = mid_floor * texel_to_ray;
  tile.origin_x = mid.t[0];
  tile.origin_y = mid.t[1];
  // World coordinates and footprints exactly every 4 texels, interpolated between (smooth).
  const int tcw = tile.width / 4, tch = tile.height / 4;
  cv::Mat coarse_wx(tch, tcw, CV_32F), coarse_wy(tch, tcw, CV_32F), coarse_fp(tch, tcw, CV_32F);
  tile.x_min = tile.y_min = 1e30;
  tile.x_max = tile.y_max = -1e30;
  for (int j = 0; j < tch; ++j) {
    float* wx = coarse_wx.ptr<float>(j);
    float* wy = coarse_wy.ptr<float>(j);
    float* fp = coarse_fp.ptr<float>(j);
    for (int i = 0; i < tcw; ++i) {
      double x, y, f;
      if (!texelOnFloor(tile.texel_to_floor, 4 * i + 1.5, 4 * j + 1.5, &x, &y, &f, nullptr) ||
          (x - mid.t[0]) * (x - mid.t[0]) + (y - mid.t[1]) * (y - mid.t[1]) > 900.0) {
        wx[i] = wy[i] = 0;
        fp[i] = std::numeric_limits<float>::infinity();
        continue;
      }
      wx[i] = static_cast<float>(x - tile.origin_x);
      wy[i] = static_cast<float>(y - tile.origin_y);
      fp[i] = static_cast<float>(f);
      tile.x_min = std::min(tile.x_min, static_cast<double>(wx[i]));
      tile.x_max = std::max(tile.x_max, static_cast<double>(wx[i]));
      tile.y_min = std::min(tile.y_min, static_cast<double>(wy[i]));
      tile.y_max = std::max(tile.y_max, static_cast<double>(wy[i]));
    }
  }
  const cv::Size tile_size(tile.width, tile.height);
  cv::resize(coarse_wx, tile.world_x, tile_size, 0, 0, cv::INTER_LINEAR);
  cv::resize(coarse_wy, tile.world_y, tile_size, 0, 0, cv::INTER_LINEAR);
  cv::resize(coarse_fp, tile.footprint, tile_size, 0, 0, cv::INTER_LINEAR);
  tile.x_min -= 0.05, tile.y_min -= 0.05, tile.x_max += 0.05, tile.y_max += 0.05;
  stage("tile");
  paintFloor(&tile);
  stage("floor");
  if (tile.x_min < tile.x_max) paintStickers(&tile);
  if (tile.x_min < tile.x_max && !occluders.empty()) paintOccluders(&tile, occluders);
  // 8-bit radiance (1 / kRadianceScale steps, far below the sensor noise) remaps 4x faster.
  cv::Mat radiance;
  cv::multiply(tile.albedo, tile.illumination, radiance, kRadianceScale, CV_8U);
  stage("stickers");

  // One remap per sub-exposure pose, averaged: motion blur from the motion itself.
  cv::Mat accumulated(height, width, CV_32F, cv::Scalar(0)), sub;
  const cv::Matx33d ray_to_texel = texel_to_ray.inv() * floor_to_mid;
  cv::Mat coarse_x(coarse_ray_x_.size(), CV_32F), coarse_y(coarse_ray_x_.size(), CV_32F), fixed_xy, fixed_fraction;
  for (const Pose& pose : poses) {
    const cv::Matx33d g = ray_to_texel * rayToFloor(pose);
    const double r20 = pose.R(2, 0), r21 = pose.R(2, 1), r22 = pose.R(2, 2);
    for (int j = 0; j < coarse_x.rows; ++j) {
      const float* rx = coarse_ray_x_.ptr<float>(j);
      const float* ry = coarse_ray_y_.ptr<float>(j);
      float* mx = coarse_x.ptr<float>(j);
      float* my = coarse_y.ptr<float>(j);
      for (int i = 0; i < coarse_x.cols; ++i) {
        const double down = r20 * rx[i] + r21 * ry[i] + r22;
        const double w = g(2, 0) * rx[i] + g(2, 1) * ry[i] + g(2, 2);
        const bool hits = down < -1e-6 && std::abs(w) > 1e-12;
        // Clamped so that the fixed-point maps (shorts) never overflow; off-tile means border.
        const double tx = (g(0, 0) * rx[i] + g(0, 1) * ry[i] + g(0, 2)) / w;
        const double ty = (g(1, 0) * rx[i] + g(1, 1) * ry[i] + g(1, 2)) / w;
        mx[i] = hits ? static_cast<float>(std::max(-1e4, std::min(3e4, tx))) : -1e4f;
        my[i] = hits ? static_cast<float>(std::max(-1e4, std::min(3e4, ty))) : -1e4f;
      }
    }
    fixedPointMaps(coarse_x, coarse_y, width, height, &fixed_xy, &fixed_fraction);
    cv::remap(radiance, sub, fixed_xy, fixed_fraction, cv::INTER_LINEAR, cv::BORDER_CONSTANT,
              cv::Scalar(0.03 * kRadianceScale));
    cv::accumulate(sub, accumulated);
  }
  accumulated *= 1.0 / (sub_count * kRadianceScale);
  stage("exposure");

  // Optics: vignetting, lens blur. Sensor: exposure, shot + read noise, gain, quantization.
  cv::Mat falloff;
  cv::addWeighted(vignette_, -conditions.vignetting, vignette_, 0.0, 1.0, falloff);
  accumulated = accumulated.mul(falloff);
  if (conditions.optics_blur_px > 0.05)
    cv::GaussianBlur(accumulated, accumulated, cv::Size(0, 0), conditions.optics_blur_px, conditions.optics_blur_px,
                     cv::BORDER_REPLICATE);
  const double electrons_per_unit =
      conditions.illuminance_lux * conditions.exposure_ms * conditions.electrons_per_lux_ms;
  cv::Mat electrons = accumulated * electrons_per_unit;
  cv::min(electrons, conditions.full_well_electrons, electrons);
  cv::max(electrons, 0.0, electrons);
  if (conditions.noise) {
    // Shot + read noise: sqrt(e + read^2) times a unit deviate. The deviates are Irwin-Hall
    // sums of four uniforms (xorshift64*), rescaled: normal to within 1 % out to 3 sigma, and
    // ten times faster than exact Gaussian deviates.
    std::uint64_t state = mixSeed(frame_seed, 0x5e75) | 1;
    const auto next = [&state]() {
      state ^= state >> 12, state ^= state << 25, state ^= state >> 27;
      return state * 0x2545F4914F6CDD1DULL;
    };
    constexpr float kUnit = 1.0f / 65536.0f;
    constexpr float kScale = 1.7320508f;  // sqrt(12 / 4): unit variance for the sum of four
    const float read2 = static_cast<float>(conditions.read_noise_electrons * conditions.read_noise_electrons);
    for (int v = 0; v < height; ++v) {
      float* e = electrons.ptr<float>(v);
      for (int u = 0; u < width; ++u) {
        const std::uint64_t r = next();
        const float sum = static_cast<float>((r & 0xffff) + ((r >> 16) & 0xffff) + ((r >> 32) & 0xffff) + (r >> 48));
        const float deviate = kScale * (sum * kUnit - 2.0f);
        e[u] += std::sqrt(e[u] + read2) * deviate;
      }
    }
  }
  frame.gain = conditions.gain > 0 ? conditions.gain : autoGain(conditions);
  electrons.convertTo(frame.image, CV_8U, frame.gain / conditions.electrons_per_dn, conditions.black_level_dn);
  stage("sensor");
  frame.nodes = nodesInView(path);
  stage("truth");
  return frame;
}

}  // namespace sim
}  // namespace ground_node_localization
