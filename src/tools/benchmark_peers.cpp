// benchmark_peers: every figure is a ratio against a peer measured in the same run on the same
// frames (interleaved frame by frame, one core), so it holds on a loaded machine.
//
//  1. ours (the core Pipeline, default parameters, as benchmark_pipeline runs it) against the
//     route a user would take without this package: libdmtx on the whole raw frame
//     (dmtxDecodeCreate on the full image, library defaults, dmtxRegionFindNext under a wall
//     budget, stopping at the first decoded symbol) and a PnP on that symbol's four corners.
//  2. libdmtx against zxing-cpp on the same crops of the code cells (cells 1..8; cell 0 is the
//     solid orientation mark) around the simulator's true cell centres: (a) the raw frame cropped
//     axis-aligned, one cell pitch square, as a user who knows where the codes are would; (b) the
//     patch our CodeReader hands its decoder (upright, grid_module_px per module, 2 modules of
//     quiet zone, cubic), built here from the true cell centres instead of the found grid.
//  3. ours against the paper's literal variant (PipelineParams::paperLiteral(): whole-frame
//     undistortion, ORB on the full frame; the same Pipeline code path, other flags).
//  4. with --decoder zxing: ours (libdmtx, the default) against ours with
//     CodeReaderParams::decoder_backend = zxing (everything else default), the full pipeline on the
//     same frames: decode, fix and identification rates, wrong payloads and ids, times.
//
// Frames: a simulated warehouse walk (sim::Walk, scenario and seed below) sampled every
// 1 / sample_hz s, 1280 x 1024 raw frames, the perturbed calibration a user would have.
// "Frames with a node": at least one node wholly in view. A payload is correct when it is
// model.payload(id, cell) of a node in view and the symbol's centre lies within one code side
// of that cell's true centre. A fix: the camera pose in the node frame (the chosen candidate)
// within fix_tolerance of the truth.
//
//   benchmark_peers [--frames N] [--seed S] [--scenario NAME] [--dmtx-budget-ms MS] [--decoder zxing]
//                   [--markdown FILE]
#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include <dmtx.h>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "ground_node_localization/code_reader.h"
#include "ground_node_localization/pipeline.h"
#include "ground_node_localization/sim/renderer.h"
#include "ground_node_localization/sim/walker.h"
#include "ground_node_localization/sim/warehouse.h"
#include "ground_node_localization/zxing_decoder.h"
#include "tool_options.h"

using namespace ground_node_localization;
namespace sim = ground_node_localization::sim;

namespace {

constexpr double kSampleHz = 4.0;         // walk sampled every 0.25 s (frames spread over the walk)
constexpr double kFixToleranceM = 0.05;   // a pose within 5 cm of the truth is a fix
constexpr double kLargePatchModulePx = 8;  // figure 2 (c)

const char* kUsage =
    "usage: benchmark_peers [--frames N] [--seed S] [--scenario NAME] [--dmtx-budget-ms MS] [--decoder zxing]\n"
    "                       [--markdown FILE]";

struct Options {
  int frames = 240;
  std::uint64_t seed = 7;
  std::string scenario = "mixed";
  double dmtx_budget_ms = 100.0;
  bool zxing_pipeline = false;  // --decoder zxing: figure 4
  std::string markdown;
};

[[noreturn]] void badArgument(const std::string& why) { tool_options::refuse("benchmark_peers", why); }

Options parseArguments(int argc, char** argv) {
  namespace po = tool_options::po;
  Options o;
  long long frames = o.frames, seed = static_cast<long long>(o.seed);
  long long budget_ms = static_cast<long long>(o.dmtx_budget_ms);
  std::string decoder = "libdmtx";
  std::string scenarios;
  for (const auto& n : sim::scenarioNames()) scenarios += (scenarios.empty() ? "" : ", ") + n;
  po::options_description options("options", 120);
  options.add_options()
      ("frames", tool_options::rangedInteger(&frames, 1, 100000, "frames")->value_name("N")->default_value(frames),
       "frames of the walk (about 0.4 s each on one core)")
      ("seed", tool_options::rangedInteger(&seed, 0, 1LL << 62, "seed")->value_name("S")->default_value(seed),
       "warehouse, walk, calibration and noise seed")
      ("scenario", po::value(&o.scenario)->value_name("NAME")->default_value(o.scenario),
       ("walk scenario (" + scenarios + ")").c_str())
      ("dmtx-budget-ms", tool_options::rangedInteger(&budget_ms, 1, 10000, "dmtx-budget-ms")->value_name("B")
                             ->default_value(budget_ms),
       "libdmtx's wall budget on the whole frame")
      ("decoder", po::value(&decoder)->value_name("NAME")->default_value(decoder),
       "zxing: also run the full pipeline with decoder_backend zxing (figure 4); libdmtx: the default, no figure 4")
      ("markdown", po::value(&o.markdown)->value_name("FILE"), "also write the table as Markdown");
  tool_options::parseOrExit("benchmark_peers", argc, argv, options, std::string(kUsage) + "\n");
  o.frames = static_cast<int>(frames);
  o.seed = static_cast<std::uint64_t>(seed);
  o.dmtx_budget_ms = static_cast<double>(budget_ms);
  try {
    sim::scenarioByName(o.scenario);
  } catch (const std::exception& e) {
    badArgument(std::string("--scenario: ") + e.what());
  }
  if (decoder == "zxing") {
    if (!zxingAvailable()) badArgument("--decoder zxing: this build has no zxing-cpp (libzxing-dev)");
    o.zxing_pipeline = true;
  } else if (decoder != "libdmtx") {
    badArgument("--decoder must be libdmtx or zxing, got '" + decoder + "'");
  }
  return o;
}

double median(std::vector<double> v) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

// ---- the peer of figure 1: what a user would write with libdmtx alone -----------------------------
struct PeerCode {
  std::string payload;
  std::array<cv::Point2f, 4> corners;  // RawCode convention, raw frame pixels (y down)
};

// libdmtx on the whole frame with its defaults (every symbol size, default scan gap, edge and
// square-deviation limits), until the first decoded symbol or the deadline.
std::vector<PeerCode> dmtxWholeFrame(const cv::Mat& frame, double budget_ms, bool* timed_out) {
  std::vector<PeerCode> out;
  *timed_out = false;
  DmtxTime deadline = dmtxTimeAdd(dmtxTimeNow(), static_cast<long>(budget_ms));
  DmtxImage* image = dmtxImageCreate(const_cast<unsigned char*>(frame.ptr<unsigned char>(0)), frame.cols, frame.rows,
                                     DmtxPack8bppK);
  if (!image) return out;
  dmtxImageSetProp(image, DmtxPropRowPadBytes, static_cast<int>(frame.step[0]) - frame.cols);
  DmtxDecode* decoder = dmtxDecodeCreate(image, 1);
  if (!decoder) {
    dmtxImageDestroy(&image);
    return out;
  }
  const double bottom_row = frame.rows - 1;  // libdmtx reports y from the bottom row
  while (out.empty()) {
    DmtxRegion* region = dmtxRegionFindNext(decoder, &deadline);
    if (!region) {
      *timed_out = dmtxTimeExceeded(deadline);
      break;
    }
    if (DmtxMessage* message = dmtxDecodeMatrixRegion(decoder, region, DmtxUndefined)) {
      PeerCode code;
      code.payload.assign(reinterpret_cast<const char*>(message->output), message->outputIdx);
      const DmtxVector2 unit[4] = {{0, 0}, {1, 0}, {1, 1}, {0, 1}};
      for (int i = 0; i < 4; ++i) {
        DmtxVector2 in = unit[i], p;
        dmtxMatrix3VMultiply(&p, &in, region->fit2raw);
        code.corners[i] = cv::Point2f(static_cast<float>(p.X), static_cast<float>(bottom_row - p.Y));
      }
      out.push_back(code);
      dmtxMessageDestroy(&message);
    }
    dmtxRegionDestroy(&region);
    if (dmtxTimeExceeded(deadline)) {
      *timed_out = true;
      break;
    }
  }
  dmtxDecodeDestroy(&decoder);
  dmtxImageDestroy(&image);
  return out;
}

// The node in view (if any) whose cell `cell` carries `payload` and sits near `centre`.
const sim::NodeInView* nodeOfPayload(const std::vector<sim::NodeInView>& nodes, const NodeModel& model,
                                     const std::string& payload, const cv::Point2f& centre, int* cell_out) {
  for (const auto& n : nodes)
    for (int cell = 1; cell <= 8; ++cell) {
      if (model.payload(n.id, cell) != payload) continue;
      const cv::Vec2d d = n.cell_centres[cell] - cv::Vec2d(centre.x, centre.y);
      if (std::hypot(d[0], d[1]) <= std::max(2.0, n.code_px)) {
        *cell_out = cell;
        return &n;
      }
    }
  return nullptr;
}

cv::Point2f centreOf(const std::array<cv::Point2f, 4>& c) { return (c[0] + c[1] + c[2] + c[3]) * 0.25f; }

// The user's pose from one symbol: its four corners against their place in the node frame (IPPE).
bool poseFromOneCode(const NodeModel& model, int cell, const std::array<cv::Point2f, 4>& corners,
                     const CameraModel& camera, cv::Vec3d* camera_in_node) {
  const auto c = model.cellCentre(cell);
  const double h = 0.5 * model.cell_size;
  const std::vector<cv::Point3d> object = {
      {c[0] - h, c[1] - h, 0}, {c[0] + h, c[1] - h, 0}, {c[0] + h, c[1] + h, 0}, {c[0] - h, c[1] + h, 0}};
  const std::vector<cv::Point2d> image(corners.begin(), corners.end());
  cv::Vec3d rvec, tvec;
  if (!cv::solvePnP(object, image, cv::Mat(camera.cameraMatrix()), camera.distortion(), rvec, tvec, false,
                    cv::SOLVEPNP_IPPE))
    return false;
  cv::Matx33d r;
  cv::Rodrigues(rvec, r);
  *camera_in_node = -(r.t() * tvec);
  return std::isfinite((*camera_in_node)[0]);
}

// The true node our result refers to: the one whose centre cell is nearest our centre point.
const sim::NodeInView* nodeOfGrid(const std::vector<sim::NodeInView>& nodes, const cv::Point2f& centre_px) {
  const sim::NodeInView* best = nullptr;
  double best_d = 1e18;
  for (const auto& n : nodes) {
    const cv::Vec2d d = n.cell_centres[4] - cv::Vec2d(centre_px.x, centre_px.y);
    const double dist = std::hypot(d[0], d[1]);
    if (dist < best_d && dist < 2.0 * n.code_px) best = &n, best_d = dist;
  }
  return best;
}

// ---- figure 2: crops and the two decoders ---------------------------------------------------------
struct CropStats {
  int crops = 0, decoded = 0, wrong = 0, l_right = 0;
  std::vector<double> ms, ms_decoded;
  void add(bool correct, bool any, bool l_ok, double t) {
    ++crops;
    if (correct) ms_decoded.push_back(t);
    decoded += correct;
    wrong += any && !correct;
    l_right += correct && l_ok;
    ms.push_back(t);
  }
};

// Angle between the code's [0] -> [1] (the L's bottom arm, node +x) and the node's +x, both in
// the same pixel frame.
bool lRight(const RawCode& code, const cv::Vec2d& node_x) {
  const cv::Point2f d = code.corners[1] - code.corners[0];
  const double n = std::hypot(d.x, d.y) * cv::norm(node_x);
  return n > 0 && (d.x * node_x[0] + d.y * node_x[1]) / n > std::cos(M_PI / 4);
}

void decodeBoth(const cv::Mat& crop, const std::string& expected, const cv::Vec2d& node_x, const DecodeRequest& request,
                DmtxCodeDecoder* dmtx, ZXingCodeDecoder* zxing, CropStats* dmtx_stats, CropStats* zxing_stats) {
  bool timed_out = false;
  Stopwatch a;
  const std::vector<RawCode> d = dmtx->decode(crop, request, &timed_out);
  const double dmtx_ms = a.elapsedMs();
  const bool d_ok = !d.empty() && d.front().payload == expected;
  dmtx_stats->add(d_ok, !d.empty(), d_ok && lRight(d.front(), node_x), dmtx_ms);
  if (!zxing) return;
  Stopwatch b;
  const std::vector<RawCode> z = zxing->decode(crop, request, &timed_out);
  const double zxing_ms = b.elapsedMs();
  const bool z_ok = !z.empty() && z.front().payload == expected;
  zxing_stats->add(z_ok, !z.empty(), z_ok && lRight(z.front(), node_x), zxing_ms);
}

// ---- the table ---------------------------------------------------------------------------------------
struct Table {
  struct Row {
    bool section = false;
    std::vector<std::string> cells;  // section: title then column names
  };
  std::vector<Row> rows;
  void section(const std::string& title, std::vector<std::string> columns) {
    columns.insert(columns.begin(), title);
    rows.push_back({true, columns});
  }
  void row(std::vector<std::string> cells) { rows.push_back({false, std::move(cells)}); }

  std::string text() const {
    std::string out;
    for (std::size_t i = 0; i < rows.size(); ++i) {
      if (!rows[i].section) continue;
      // Widths over this section.
      std::size_t end = i + 1;
      while (end < rows.size() && !rows[end].section) ++end;
      std::vector<std::size_t> width(rows[i].cells.size() - 1, 0);
      width[0] = 0;
      for (std::size_t j = i; j < end; ++j) {
        const auto& cells = rows[j].cells;
        for (std::size_t k = rows[j].section ? 1 : 0; k < cells.size(); ++k) {
          const std::size_t col = rows[j].section ? k - 1 : k;
          if (col < width.size()) width[col] = std::max(width[col], cells[k].size());
        }
      }
      out += "\n" + rows[i].cells[0] + "\n";
      for (std::size_t j = i; j < end; ++j) {
        const auto& cells = rows[j].cells;
        std::string line = " ";
        for (std::size_t col = 0; col < width.size(); ++col) {
          const std::size_t k = rows[j].section ? col + 1 : col;
          const std::string cell = k < cells.size() ? cells[k] : "";
          const std::string pad(width[col] - std::min(width[col], cell.size()), ' ');
          line += " " + (col == 0 ? cell + pad : pad + cell) + " ";
          if (col + 1 < width.size()) line += "|";
        }
        out += line + "\n";
      }
    }
    return out;
  }
  std::string markdown() const {
    std::string out;
    for (const auto& r : rows) {
      if (r.section) {
        out += "\n**" + r.cells[0] + "**\n\n|";
        for (std::size_t k = 1; k < r.cells.size(); ++k) out += " " + r.cells[k] + " |";
        out += "\n|";
        for (std::size_t k = 1; k < r.cells.size(); ++k) out += k == 1 ? " --- |" : " ---: |";
        out += "\n";
      } else {
        out += "|";
        for (const auto& c : r.cells) out += " " + c + " |";
        out += "\n";
      }
    }
    return out;
  }
};

std::string fmt(const char* format, double v) {
  if (!std::isfinite(v)) return "n/a";
  char buffer[64];
  std::snprintf(buffer, sizeof(buffer), format, v);
  return buffer;
}
std::string percent(int n, int d) {
  char buffer[64];
  if (d <= 0) return "n/a";
  std::snprintf(buffer, sizeof(buffer), "%.1f %% (%d/%d)", 100.0 * n / d, n, d);
  return buffer;
}
std::string ratio(double a, double b) {
  if (!(std::isfinite(a) && std::isfinite(b))) return "n/a";
  if (b == 0) return a == 0 ? "n/a (both 0)" : "inf (peer 0)";
  return fmt("%.2f", a / b);
}
double rate(int n, int d) { return d > 0 ? static_cast<double>(n) / d : NAN; }

struct FrameMethod {  // per method over the frames of figures 1, 3 and 4
  int decoded = 0, fixes = 0, identified_fixes = 0;
  int decoded_two = 0;           // frames with >= 2 correct payloads (the pipeline's identification needs 2)
  int wrong_accepted = 0;        // accepted payloads that are not a node in view's cell there
  int wrong_read = 0;            // payloads read (accepted or refused) that are not
  int wrong_ids = 0;             // poses naming a node id other than the true one
  std::vector<double> decode_ms;  // the pipeline's "decode" stage, frames with a whole node, when attempted
  std::vector<double> ms_with_node, ms_without_node;
  std::vector<double> position_error_m;  // of every pose on a frame with a node (before the 5 cm test)
};

}  // namespace

int main(int argc, char** argv) {
  const Options o = parseArguments(argc, argv);
  std::ofstream markdown_file;
  if (!o.markdown.empty()) {
    markdown_file.open(o.markdown);
    if (!markdown_file) {
      std::fprintf(stderr, "benchmark_peers: cannot write %s\n", o.markdown.c_str());
      return 1;
    }
  }
  cv::setNumThreads(1);
  const NodeModel model;
  sim::WarehouseOptions warehouse_options;
  auto warehouse = std::make_shared<sim::Warehouse>(warehouse_options, model, o.seed);
  const NodeMap surveyed = warehouse->surveyedMap();
  const sim::CameraIntrinsics optics = sim::CameraIntrinsics::referenceDevice();
  const CameraModel camera(sim::toCalibration(sim::perturbCalibration(optics, sim::CalibrationError(), o.seed)));
  sim::Renderer renderer(warehouse, optics);
  const sim::Scenario scenario = sim::scenarioByName(o.scenario);
  sim::WalkOptions walk_options;
  walk_options.duration_s = o.frames / kSampleHz + 0.1;
  const sim::Walk walk(*warehouse, scenario, walk_options, o.seed);
  const double exposure_s = scenario.conditions.exposure_ms * 1e-3;

  Pipeline ours(surveyed, camera, PipelineParams());
  Pipeline literal(surveyed, camera, PipelineParams::paperLiteral());
  std::unique_ptr<Pipeline> ours_zxing;
  if (o.zxing_pipeline) {
    PipelineParams zxing_params;
    zxing_params.reader.decoder_backend = DecoderBackend::kZxing;
    ours_zxing = std::make_unique<Pipeline>(surveyed, camera, zxing_params);
  }
  DmtxCodeDecoder crop_dmtx;
  std::unique_ptr<ZXingCodeDecoder> crop_zxing;
  if (zxingAvailable()) crop_zxing = std::make_unique<ZXingCodeDecoder>();
  const CodeReaderParams reader_params;  // the patch figure uses the core's settings

  FrameMethod m_ours, m_literal, m_peer, m_zxing;
  int frames_with_node = 0, peer_timeouts = 0;
  CropStats raw_dmtx, raw_zxing, patch_dmtx, patch_zxing, patch8_dmtx, patch8_zxing;
  Stopwatch run_clock;
  std::fprintf(stderr, "benchmark_peers: %d frames (%s walk, seed %llu)", o.frames, o.scenario.c_str(),
               static_cast<unsigned long long>(o.seed));
  for (int k = 0; k < o.frames; ++k) {
    if (k % 20 == 0) std::fprintf(stderr, ".");
    const double start = k / kSampleHz;
    const sim::ExposurePath path = [&](double f) { return walk.cameraInMap(start + f * exposure_s); };
    const sim::RenderedFrame frame = renderer.render(path, scenario.conditions, sim::mixSeed(o.seed, 0xbe7c, k));
    bool whole = false;
    for (const auto& n : frame.nodes) whole = whole || n.whole;
    frames_with_node += whole;

    // Figures 1 and 3: the three methods on the same frame, one after the other.
    const auto runOurs = [&](Pipeline& pipeline, FrameMethod* m) {
      Stopwatch clock;
      const PipelineResult r = pipeline.process(frame.image);
      const double ms = clock.elapsedMs();
      (whole ? m->ms_with_node : m->ms_without_node).push_back(ms);
      if (!whole) return;
      int correct = 0;
      for (const auto& c : r.codes.codes) {
        int cell = 0;
        const bool ok = nodeOfPayload(frame.nodes, model, c.payload, c.centre, &cell) != nullptr;
        correct += ok;
        m->wrong_read += !ok;
        m->wrong_accepted += !ok && c.accepted;
      }
      m->decoded += correct > 0;
      m->decoded_two += correct >= 2;
      if (r.codes.attempted)
        for (const auto& t : r.times)
          if (t.name == "decode") m->decode_ms.push_back(t.ms);
      if (!r.fix || r.pose.camera_in_node.empty()) return;
      const sim::NodeInView* truth = nodeOfGrid(frame.nodes, r.pose.image_points[4]);
      if (!truth) return;
      m->wrong_ids += r.pose.node_id >= 0 && r.pose.node_id != truth->id;
      const double error = cv::norm(r.pose.camera_in_node[0].translation - truth->camera_in_node.t);
      m->position_error_m.push_back(error);
      const bool fix = error < kFixToleranceM;
      m->fixes += fix;
      m->identified_fixes += fix && r.pose.node_id == truth->id;
    };
    runOurs(ours, &m_ours);
    runOurs(literal, &m_literal);
    if (ours_zxing) runOurs(*ours_zxing, &m_zxing);
    {
      Stopwatch clock;
      bool timed_out = false;
      const std::vector<PeerCode> codes = dmtxWholeFrame(frame.image, o.dmtx_budget_ms, &timed_out);
      const sim::NodeInView* truth = nullptr;
      int cell = 0;
      cv::Vec3d position;
      bool posed = false;
      if (!codes.empty()) {
        truth = nodeOfPayload(frame.nodes, model, codes.front().payload, centreOf(codes.front().corners), &cell);
        // A user would pose on any well-formed payload; only a correct one can be scored.
        if (truth) posed = poseFromOneCode(model, cell, codes.front().corners, camera, &position);
      }
      const double ms = clock.elapsedMs();
      peer_timeouts += timed_out;
      (whole ? m_peer.ms_with_node : m_peer.ms_without_node).push_back(ms);
      if (whole && truth) {
        ++m_peer.decoded;
        if (posed) m_peer.position_error_m.push_back(cv::norm(position - truth->camera_in_node.t));
        const bool fix = posed && cv::norm(position - truth->camera_in_node.t) < kFixToleranceM;
        m_peer.fixes += fix;
        m_peer.identified_fixes += fix;
      }
    }

    // Figure 2: the code cells of every whole node.
    for (const auto& n : frame.nodes) {
      if (!n.whole) continue;
      const auto& l = n.cell_centres;
      const cv::Vec2d node_x = n.sticker_corners[1] - n.sticker_corners[0];
      // Lattice axes, one pitch along node +x and +y (as CodeReader computes them from the grid).
      cv::Vec2d x_axis(0, 0), y_axis(0, 0);
      for (int r = 0; r < 3; ++r) x_axis += (l[3 * r + 2] - l[3 * r]) * (0.5 / 3);
      for (int c = 0; c < 3; ++c) y_axis += (l[c] - l[6 + c]) * (0.5 / 3);
      for (int cell = 1; cell <= 8; ++cell) {
        const std::string expected = model.payload(n.id, cell);
        // (a) axis-aligned raw crop, one local pitch square.
        const int r = cell / 3, c = cell % 3;
        double pitch = 0;
        const int dr[4] = {-1, 1, 0, 0}, dc[4] = {0, 0, -1, 1};
        for (int q = 0; q < 4; ++q) {
          const int rr = r + dr[q], cc = c + dc[q];
          if (rr < 0 || rr > 2 || cc < 0 || cc > 2) continue;
          pitch = std::max(pitch, cv::norm(l[3 * rr + cc] - l[cell]));
        }
        const int side = std::max(8, static_cast<int>(std::lround(pitch)));
        const cv::Rect rect(static_cast<int>(std::lround(l[cell][0] - 0.5 * side)),
                            static_cast<int>(std::lround(l[cell][1] - 0.5 * side)), side, side);
        if ((rect & cv::Rect(0, 0, frame.image.cols, frame.image.rows)) != rect) continue;
        const cv::Mat crop = frame.image(rect);
        DecodeRequest raw_request;
        raw_request.code_modules = model.code_modules;
        raw_request.min_edge_px = static_cast<int>(std::floor(0.5 * pitch * 0.7));
        raw_request.max_edge_px = static_cast<int>(std::ceil(0.5 * pitch * 1.3 * 1.42));
        raw_request.time_budget_ms = reader_params.time_budget_ms;
        raw_request.max_codes = 1;
        raw_request.scan_gap_px = reader_params.scan_gap_px;
        raw_request.square_deviation_deg = reader_params.square_deviation_deg;
        raw_request.edge_threshold = reader_params.edge_threshold;
        decodeBoth(crop, expected, node_x, raw_request, &crop_dmtx, crop_zxing.get(), &raw_dmtx, &raw_zxing);

        // (b), (c) CodeReader's patch (code_reader.cpp readWithGrid), from the true cell centres, at
        // grid_module_px (default 4) and at 8 px per module.
        const auto patchAt = [&](double m) {
          const double modules_per_pitch = model.cell_pitch / model.moduleSize();
          const int patch_side = static_cast<int>(std::lround((model.code_modules + 4) * m));
          const cv::Vec2d ux = x_axis * (1.0 / (modules_per_pitch * m));
          const cv::Vec2d uy = -y_axis * (1.0 / (modules_per_pitch * m));
          const double c0 = (patch_side - 1) / 2.0;
          const cv::Matx23d patch_to_image(ux[0], uy[0], l[cell][0] - c0 * (ux[0] + uy[0]), ux[1], uy[1],
                                           l[cell][1] - c0 * (ux[1] + uy[1]));
          cv::Mat patch;
          cv::warpAffine(frame.image, patch, patch_to_image, cv::Size(patch_side, patch_side),
                         cv::INTER_CUBIC | cv::WARP_INVERSE_MAP, cv::BORDER_REPLICATE);
          DecodeRequest request = raw_request;
          request.min_edge_px = static_cast<int>(std::floor(model.code_modules * m * 0.7));
          request.max_edge_px = static_cast<int>(std::ceil(model.code_modules * m * 1.3));
          return std::make_pair(patch, request);
        };
        const auto [patch4, request4] = patchAt(reader_params.grid_module_px);
        decodeBoth(patch4, expected, cv::Vec2d(1, 0), request4, &crop_dmtx, crop_zxing.get(), &patch_dmtx, &patch_zxing);
        const auto [patch8, request8] = patchAt(kLargePatchModulePx);
        decodeBoth(patch8, expected, cv::Vec2d(1, 0), request8, &crop_dmtx, crop_zxing.get(), &patch8_dmtx,
                   &patch8_zxing);
      }
    }
  }
  std::fprintf(stderr, " %.0f s\n", run_clock.elapsedMs() / 1000);

  // ---- the table ----
  Table t;
  const auto ms = [](double v) { return fmt("%.2f ms", v); };
  const std::string n_with = std::to_string(frames_with_node), n_all = std::to_string(o.frames);
  t.section("1. ours vs libdmtx on the whole raw frame (defaults, " + fmt("%.0f", o.dmtx_budget_ms) +
                " ms budget, first symbol, PnP on its 4 corners); " + n_with + " of " + n_all +
                " frames with a whole node",
            {"figure", "ours", "libdmtx whole frame", "ours / peer"});
  t.row({"decode rate (>= 1 correct payload)", percent(m_ours.decoded, frames_with_node),
         percent(m_peer.decoded, frames_with_node),
         ratio(rate(m_ours.decoded, frames_with_node), rate(m_peer.decoded, frames_with_node))});
  t.row({"fix rate (pose within 5 cm)", percent(m_ours.fixes, frames_with_node), percent(m_peer.fixes, frames_with_node),
         ratio(rate(m_ours.fixes, frames_with_node), rate(m_peer.fixes, frames_with_node))});
  t.row({"fix rate with the right node id", percent(m_ours.identified_fixes, frames_with_node),
         percent(m_peer.identified_fixes, frames_with_node),
         ratio(rate(m_ours.identified_fixes, frames_with_node), rate(m_peer.identified_fixes, frames_with_node))});
  t.row({"position error of the poses given, median", fmt("%.1f cm", 100 * median(m_ours.position_error_m)),
         fmt("%.1f cm", 100 * median(m_peer.position_error_m)),
         ratio(median(m_ours.position_error_m), median(m_peer.position_error_m))});
  t.row({"time per frame with a node, median", ms(median(m_ours.ms_with_node)), ms(median(m_peer.ms_with_node)),
         ratio(median(m_ours.ms_with_node), median(m_peer.ms_with_node))});
  t.row({"time per frame without a node, median", ms(median(m_ours.ms_without_node)),
         ms(median(m_peer.ms_without_node)), ratio(median(m_ours.ms_without_node), median(m_peer.ms_without_node))});
  t.row({"frames where libdmtx hit the budget", "", percent(peer_timeouts, o.frames), ""});

  const std::string z_name = crop_zxing ? "zxing-cpp" : "zxing-cpp (not built)";
  const auto cropRows = [&](const char* what, const CropStats& d, const CropStats& z) {
    t.row({std::string(what) + ": decode rate", percent(d.decoded, d.crops), percent(z.decoded, z.crops),
           ratio(rate(z.decoded, z.crops), rate(d.decoded, d.crops))});
    t.row({std::string(what) + ": time per crop, median", ms(median(d.ms)), ms(median(z.ms)),
           ratio(median(z.ms), median(d.ms))});
    t.row({std::string(what) + ": time per decoded crop, median", ms(median(d.ms_decoded)), ms(median(z.ms_decoded)),
           ratio(median(z.ms_decoded), median(d.ms_decoded))});
    t.row({std::string(what) + ": wrong payloads / L orientation right", std::to_string(d.wrong) + " / " + percent(d.l_right, d.decoded),
           std::to_string(z.wrong) + " / " + percent(z.l_right, z.decoded), ""});
  };
  t.section("2. libdmtx vs zxing-cpp (DataMatrix only) on the same crops of the code cells 1-8 of every whole node",
            {"figure", "libdmtx", z_name, "zxing / libdmtx"});
  cropRows("(a) raw crop, 1 pitch square", raw_dmtx, raw_zxing);
  cropRows(("(b) CodeReader's patch, " + fmt("%.0f", reader_params.grid_module_px) + " px/module").c_str(), patch_dmtx, patch_zxing);
  cropRows("(c) the same patch at 8 px/module", patch8_dmtx, patch8_zxing);
  t.row({"zxing on (c) vs libdmtx on (b) (today's CodeReader): decode rate", percent(patch_dmtx.decoded, patch_dmtx.crops),
         percent(patch8_zxing.decoded, patch8_zxing.crops),
         ratio(rate(patch8_zxing.decoded, patch8_zxing.crops), rate(patch_dmtx.decoded, patch_dmtx.crops))});
  t.row({"zxing on (c) vs libdmtx on (b): time per crop, median", ms(median(patch_dmtx.ms)), ms(median(patch8_zxing.ms)),
         ratio(median(patch8_zxing.ms), median(patch_dmtx.ms))});

  t.section("3. ours vs the paper's literal pipeline (whole-frame undistortion, ORB on the full frame), same frames",
            {"figure", "ours", "paper literal", "ours / literal"});
  t.row({"time per frame with a node, median", ms(median(m_ours.ms_with_node)), ms(median(m_literal.ms_with_node)),
         ratio(median(m_ours.ms_with_node), median(m_literal.ms_with_node))});
  t.row({"time per frame without a node, median", ms(median(m_ours.ms_without_node)),
         ms(median(m_literal.ms_without_node)), ratio(median(m_ours.ms_without_node), median(m_literal.ms_without_node))});
  std::vector<double> all_ours = m_ours.ms_with_node, all_literal = m_literal.ms_with_node;
  all_ours.insert(all_ours.end(), m_ours.ms_without_node.begin(), m_ours.ms_without_node.end());
  all_literal.insert(all_literal.end(), m_literal.ms_without_node.begin(), m_literal.ms_without_node.end());
  t.row({"time per frame, all frames, median", ms(median(all_ours)), ms(median(all_literal)),
         ratio(median(all_ours), median(all_literal))});
  t.row({"fix rate (pose within 5 cm)", percent(m_ours.fixes, frames_with_node),
         percent(m_literal.fixes, frames_with_node),
         ratio(rate(m_ours.fixes, frames_with_node), rate(m_literal.fixes, frames_with_node))});

  if (ours_zxing) {
    t.section("4. ours with libdmtx (default) vs ours with decoder_backend zxing (zxing_module_px " +
                  fmt("%.0f", CodeReaderParams().zxing_module_px) + "), full pipeline, same frames; " + n_with +
                  " of " + n_all + " frames with a whole node",
              {"figure", "libdmtx", "zxing", "zxing / libdmtx"});
    const auto both = [&](const char* what, int a, int b) {
      t.row({what, percent(a, frames_with_node), percent(b, frames_with_node),
             ratio(rate(b, frames_with_node), rate(a, frames_with_node))});
    };
    both("decode rate (>= 1 correct payload)", m_ours.decoded, m_zxing.decoded);
    both(">= 2 correct payloads", m_ours.decoded_two, m_zxing.decoded_two);
    both("fix rate (pose within 5 cm)", m_ours.fixes, m_zxing.fixes);
    both("fix rate with the right node id", m_ours.identified_fixes, m_zxing.identified_fixes);
    t.row({"wrong payloads read / accepted", std::to_string(m_ours.wrong_read) + " / " + std::to_string(m_ours.wrong_accepted),
           std::to_string(m_zxing.wrong_read) + " / " + std::to_string(m_zxing.wrong_accepted), ""});
    t.row({"poses with a wrong node id", std::to_string(m_ours.wrong_ids), std::to_string(m_zxing.wrong_ids), ""});
    t.row({"position error of the poses given, median", fmt("%.1f cm", 100 * median(m_ours.position_error_m)),
           fmt("%.1f cm", 100 * median(m_zxing.position_error_m)),
           ratio(median(m_zxing.position_error_m), median(m_ours.position_error_m))});
    t.row({"decode stage when attempted, median", ms(median(m_ours.decode_ms)), ms(median(m_zxing.decode_ms)),
           ratio(median(m_zxing.decode_ms), median(m_ours.decode_ms))});
    t.row({"time per frame with a node, median", ms(median(m_ours.ms_with_node)), ms(median(m_zxing.ms_with_node)),
           ratio(median(m_zxing.ms_with_node), median(m_ours.ms_with_node))});
  }

  std::printf("benchmark_peers: %d frames of %d x %d (%s walk sampled at %.0f Hz, seed %llu), one core "
              "(cv::setNumThreads(1)); methods interleaved frame by frame\n",
              o.frames, optics.width, optics.height, o.scenario.c_str(), kSampleHz,
              static_cast<unsigned long long>(o.seed));
  std::fputs(t.text().c_str(), stdout);
  if (!o.markdown.empty()) {
    markdown_file << "`benchmark_peers --frames " << o.frames << " --seed " << o.seed << " --scenario " << o.scenario
                  << " --dmtx-budget-ms " << o.dmtx_budget_ms << (o.zxing_pipeline ? " --decoder zxing" : "")
                  << "`: " << o.frames << " frames of " << optics.width
                  << " x " << optics.height << ", one core, methods interleaved frame by frame.\n"
                  << t.markdown();
    if (!markdown_file) {
      std::fprintf(stderr, "benchmark_peers: writing %s failed\n", o.markdown.c_str());
      return 1;
    }
  }
  return 0;
}
