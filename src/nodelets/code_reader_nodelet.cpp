// CodeReader: region of interest -> the 3 x 3 grid and the DataMatrix payloads, validated.
//
// Thin over the core's GridFinder and CodeReader: the codes are decoded cell by cell
// on the grid (far more reliable on 15 mm codes than a search of the whole region), and the grid
// goes on to PoseEstimator in the same message. Pairs ground_node/image with ground_node/region by exact stamp
// (both come from NodeDetector in the same manager: the image is the same pointer) and publishes
// one CodeReading per frame on ground_node/codes, also when it skipped decoding (no region,
// blurred frame, disabled), so that PoseEstimator never waits.
#include <dynamic_reconfigure/server.h>
#include <message_filters/subscriber.h>
#include <message_filters/time_synchronizer.h>
#include <nodelet/nodelet.h>
#include <pluginlib/class_list_macros.hpp>
#include <ros/ros.h>

#include <boost/thread/recursive_mutex.hpp>
#include <algorithm>
#include <memory>
#include <mutex>

#include "ground_node_localization/CodeReaderConfig.h"
#include "ground_node_localization/CodeReading.h"
#include "ground_node_localization/code_reader.h"
#include "ground_node_localization/grid_finder.h"
#include "ground_node_localization/node_tracker.h"
#include "ground_node_localization/node_map.h"
#include "ground_node_localization/zxing_decoder.h"
#include "callback_guard.h"
#include "ros_conversions.h"
#include "nodelet_startup.h"
#include "stage_params.h"
#include "stage_diagnostics.h"

namespace ground_node_localization {

class CodeReaderNodelet : public nodelet::Nodelet {
 public:
  // Inputs and timers stop first, so that no callback runs while the members go away.
  ~CodeReaderNodelet() override {
    diagnostics_.stop();
    image_sub_.unsubscribe();
    region_sub_.unsubscribe();
  }

 private:
  using Config = CodeReaderConfig;

  void onInit() override;
  void connectCb();
  void onFrame(const sensor_msgs::ImageConstPtr& image, const NodeRegionConstPtr& region);
  void frame(const sensor_msgs::ImageConstPtr& image, const NodeRegionConstPtr& region);
  void onReconfigure(Config& config, uint32_t level);

  std::unique_ptr<NodeMap> node_map_;
  std::unique_ptr<CodeReader> reader_;         // frame path only
  std::unique_ptr<GridFinder> grid_finder_;     // frame path only
  CameraModelCache camera_cache_;               // frame path only
  bool decode_without_grid_ = false;            // frame path only

  std::mutex params_mutex_;  // guards the pending values below
  CodeReaderParams pending_params_;
  GridFinderParams pending_grid_params_;
  bool pending_enabled_ = true;
  bool pending_decode_without_grid_ = false;
  bool params_changed_ = true;
  bool enabled_ = true;  // frame path only
  boost::recursive_mutex config_mutex_;
  std::unique_ptr<dynamic_reconfigure::Server<Config>> reconfigure_server_;
  Config accepted_config_;  // what a refused reconfigure goes back to

  std::mutex connect_mutex_;
  message_filters::Subscriber<sensor_msgs::Image> image_sub_;
  message_filters::Subscriber<NodeRegion> region_sub_;
  std::unique_ptr<message_filters::TimeSynchronizer<sensor_msgs::Image, NodeRegion>> sync_;
  bool subscribed_ = false;
  ros::Publisher codes_pub_;

  long attempts_ = 0, successes_ = 0;  // frame path only
  StageDiagnostics diagnostics_;
};

void CodeReaderNodelet::onInit() {
  ros::NodeHandle& nh = getNodeHandle();
  ros::NodeHandle& pnh = getPrivateNodeHandle();
  node_map_.reset(new NodeMap(loadNodeMapParam(pnh, getName())));
  // The shipped defaults (cfg, config/default_params.yaml) ask for zxing. A build without zxing-cpp
  // (Noetic's platform has none) starts with libdmtx instead of refusing every launch; a reconfigure
  // to zxing at run time is still refused.
  int requested_backend = Config::__getDefault__().decoder_backend;
  pnh.getParam("decoder_backend", requested_backend);
  if (requested_backend == CodeReader_zxing && !zxingAvailable()) {
    NODELET_WARN("decoder_backend 1 (zxing) asked for, but this build has no zxing-cpp: decoding with libdmtx "
                 "(decoder_backend 0), which identifies fewer nodes (README, decoders). Install libzxing-dev and "
                 "rebuild with GROUND_NODE_LOCALIZATION_WITH_ZXING=ON, or set decoder_backend: 0 to silence this.");
    pnh.setParam("decoder_backend", static_cast<int>(CodeReader_libdmtx));
  }
  const Config config = startupConfig<Config>(pnh, getName(), "cfg/CodeReader.cfg");
  pending_params_ = toParams(config);
  pending_grid_params_ = gridParams(config);
  pending_enabled_ = config.enabled;
  pending_decode_without_grid_ = config.decode_without_grid;
  accepted_config_ = config;
  requireValid(pending_grid_params_.validate(), getName(), "cfg/CodeReader.cfg");
  reconfigure_server_.reset(new dynamic_reconfigure::Server<Config>(config_mutex_, pnh));
  reconfigure_server_->setCallback(
      boost::bind(&CodeReaderNodelet::onReconfigure, this, boost::placeholders::_1, boost::placeholders::_2));

  diagnostics_.start(nh, pnh, getName(), "code reading");

  sync_.reset(new message_filters::TimeSynchronizer<sensor_msgs::Image, NodeRegion>(10));
  sync_->connectInput(image_sub_, region_sub_);
  sync_->registerCallback(boost::bind(&CodeReaderNodelet::onFrame, this, boost::placeholders::_1, boost::placeholders::_2));
  std::lock_guard<std::mutex> lock(connect_mutex_);
  const ros::SubscriberStatusCallback connect = boost::bind(&CodeReaderNodelet::connectCb, this);
  codes_pub_ = nh.advertise<CodeReading>("ground_node/codes", 5, connect, connect);
}

void CodeReaderNodelet::connectCb() {
  guarded(getName(), "connect", &diagnostics_, [&]() {
    std::lock_guard<std::mutex> lock(connect_mutex_);
    ros::NodeHandle& nh = getNodeHandle();
    if (codes_pub_.getNumSubscribers() == 0) {
      image_sub_.unsubscribe();
      region_sub_.unsubscribe();
      subscribed_ = false;
    } else if (!subscribed_) {
      image_sub_.subscribe(nh, "ground_node/image", 5);
      region_sub_.subscribe(nh, "ground_node/region", 5);
      subscribed_ = true;
    }
  });
}

// A refused config goes back to the last accepted one: dynamic_reconfigure stores and advertises the
// config as this callback leaves it.
void CodeReaderNodelet::onReconfigure(Config& config, uint32_t) {
  acceptOrRestore(getName(), &diagnostics_, config, &accepted_config_, [&]() {
    const CodeReaderParams params = toParams(config);
    const GridFinderParams grid_params = gridParams(config);
    if (!acceptReconfigure(params, getName()) || !acceptReconfigure(grid_params, getName())) return false;
    std::lock_guard<std::mutex> lock(params_mutex_);
    pending_params_ = params;
    pending_grid_params_ = grid_params;
    pending_enabled_ = config.enabled;
    pending_decode_without_grid_ = config.decode_without_grid;
    params_changed_ = true;
    return true;
  });
}

void CodeReaderNodelet::onFrame(const sensor_msgs::ImageConstPtr& image, const NodeRegionConstPtr& region) {
  if (guarded(getName(), "frame", &diagnostics_, [&]() { frame(image, region); })) return;
  guarded(getName(), "frame", &diagnostics_, [&]() {  // the next stage still gets this frame, refused
    CodeReadingPtr out(new CodeReading);
    out->header = region->header;
    out->region = *region;
    out->region.found = false;
    out->region.reason = "internal_error";
    out->skipped_because = "internal_error";
    codes_pub_.publish(out);
  });
}

void CodeReaderNodelet::frame(const sensor_msgs::ImageConstPtr& image, const NodeRegionConstPtr& region) {
  Stopwatch total;
  {
    std::lock_guard<std::mutex> lock(params_mutex_);
    if (params_changed_ || !reader_) {
      reader_.reset(new CodeReader(node_map_->model(), node_map_.get(), pending_params_));
      grid_finder_.reset(new GridFinder(node_map_->model(), pending_grid_params_));
      enabled_ = pending_enabled_;
      decode_without_grid_ = pending_decode_without_grid_;
      params_changed_ = false;
    }
  }
  CodeReadingPtr out(new CodeReading);
  out->header = region->header;
  out->region = *region;
  out->attempted = false;
  std::string error;
  const CameraModel* camera = region->found ? camera_cache_.update(region->camera_info, &error) : nullptr;
  if (!region->found) {
    out->skipped_because = "no_roi";
  } else if (!camera) {
    out->skipped_because = "bad_calibration";  // NodeDetector refuses such frames; kept for safety
  } else if (image->encoding != sensor_msgs::image_encodings::MONO8) {
    // NodeDetector passes on mono8 for every frame it found a region in: anything else is a bug.
    const std::string message = "ground_node/image is " + image->encoding + ", expected mono8 from NodeDetector";
    NODELET_ERROR_THROTTLE(5.0, "%s", message.c_str());
    diagnostics_.refuse("unexpected_encoding", message);
    out->skipped_because = "bad_image";
  } else {
    cv_bridge::CvImageConstPtr holder;  // no copy
    cv::Mat mono8;
    const std::string image_error = toMono8(image, &holder, &mono8);
    if (!image_error.empty()) throw std::invalid_argument(image_error);
    out->image_address = reinterpret_cast<uint64_t>(mono8.data);
    const NodeRoi roi = roiFromMsg(*region);
    // The grid first: the codes are then decoded cell by cell, and PoseEstimator reuses it. A tracked
    // region (a predicted node's window) is verified against the predicted lattice, not searched, and
    // the grid counts only where the prediction puts the node.
    GridPrediction prediction;
    PredictedNode gate;
    TrackerParams gate_params;
    NodeGrid grid;
    if (predictionFromMsg(*region, &prediction, &gate, &gate_params)) {
      grid = verifyPredictedNode(*grid_finder_, mono8, prediction, gate, gate_params, *camera);
    } else if (region->found_by == NodeRegion::FOUND_BY_TRACKING) {
      grid.reason = FailureReason::kNoGrid;
      grid.detail = "the region's prediction is not usable (a field is not finite)";
      diagnostics_.refuse("bad_prediction", grid.detail);
    } else {
      grid = grid_finder_->find(mono8, roi, *camera);
    }
    fillGridMsg(grid, out.get());
    // Several nodes in view: the other predicted nodes, verified alike, for one PnP over all of them.
    if (grid.found && grid.labelled && !region->joint_node_ids.empty()) {
      std::vector<JointPrediction> joint;
      std::string joint_error;
      if (!jointPredictionsFromMsg(*region, &joint, &joint_error)) {
        NODELET_ERROR_THROTTLE(5.0, "%s: %s; only the target node is verified", getName().c_str(), joint_error.c_str());
        diagnostics_.refuse("bad_prediction", joint_error);
      }
      std::vector<OtherNodeGrid> others;
      Stopwatch joint_lap;
      for (const JointPrediction& p : joint) {
        const NodeGrid other = grid_finder_->verify(mono8, p.grid, *camera);
        if (other.found && gridMatchesPrediction(other, p.gate, gate_params)) others.push_back({p.gate.node_id, other});
      }
      fillJointGridsMsg(others, out.get());
      if (!joint.empty()) appendTimes({{"verify_joint", joint_lap.lapMs()}}, &out->stage_names, &out->stage_ms);
    }
    if (!enabled_) {
      out->skipped_because = "disabled";
    } else if (!grid.found && !decode_without_grid_) {
      out->skipped_because = "no_grid";  // a payload could not be checked against its cell anyway
    } else {
      // The codes are matched against the map where nothing else names the node, or where the track's
      // name rests on an unconfirmed start (only a read node confirms it).
      const bool identity_unknown = identityNeedsCodes(region->tracking_reason) || region->identity_unconfirmed;
      const long long tracked_node_id =
          region->found_by == NodeRegion::FOUND_BY_TRACKING ? region->predicted_node_id : -1;
      const CodeReadResult result =
          reader_->read(mono8, roi, grid.found ? &grid : nullptr, identity_unknown, tracked_node_id);
      fillCodeReadingMsg(result, out.get());
      if (result.match.attempted) {
        diagnostics_.total("codes matched against the map (frames)");
        if (result.match.matched) diagnostics_.total("nodes named by matched codes");
        diagnostics_.set("last code match", result.match.detail);
      } else if (identity_unknown && result.match.detail.find("max_candidates") != std::string::npos) {
        // Not an input fault: the site's map is larger than the matcher is allowed to score.
        const std::string message = "code matching is off for this map: " + result.match.detail +
                                    " (code_reader/match_max_candidates; nodes whose codes do not decode are "
                                    "named only by the odometry or a start pose)";
        NODELET_WARN_THROTTLE(60.0, "%s: %s", getName().c_str(), message.c_str());
        diagnostics_.setWarning(message);
      }
      if (result.attempted) {
        ++attempts_;
        if (result.node_id >= 0 || std::any_of(result.codes.begin(), result.codes.end(),
                                               [](const DecodedCode& c) { return c.accepted; }))
          ++successes_;
        diagnostics_.set("decode success ratio", std::to_string(static_cast<double>(successes_) / attempts_));
      }
    }
    diagnostics_.ok();
  }
  codes_pub_.publish(out);
  diagnostics_.frame(total.elapsedMs());
}

}  // namespace ground_node_localization

PLUGINLIB_EXPORT_CLASS(ground_node_localization::CodeReaderNodelet, nodelet::Nodelet)
