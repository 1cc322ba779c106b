// dynamic_reconfigure configs (cfg/*.cfg) -> the core's parameter structs. The .cfg files mirror
// the structs' defaults and ranges; test_stage_params checks that they agree.
#pragma once

#include "ground_node_localization/CodeReaderConfig.h"
#include "ground_node_localization/NodeDetectorConfig.h"
#include "ground_node_localization/PoseEstimatorConfig.h"
#include "ground_node_localization/code_reader.h"
#include "ground_node_localization/grid_finder.h"
#include "ground_node_localization/localizer.h"
#include "ground_node_localization/node_detector.h"
#include "ground_node_localization/node_tracker.h"
#include "ground_node_localization/param_file.h"
#include "ground_node_localization/pose_estimator.h"

namespace ground_node_localization {

NodeDetectorParams toParams(const NodeDetectorConfig& config);
/// The tracking group of NodeDetector's config (search_on_miss is the Pipeline's: the nodelets search the
/// next frame instead, after max_track_misses).
TrackerParams trackerParams(const NodeDetectorConfig& config);
CodeReaderParams toParams(const CodeReaderConfig& config);
/// The orientation, pose and output fields (CodeReader finds the grid).
PoseEstimatorParams toParams(const PoseEstimatorConfig& config);
/// The fusion group of PoseEstimator's config (the start node comes from private parameters).
LocalizerParams localizerParams(const PoseEstimatorConfig& config);
/// The grid finder's fields, which CodeReader's config holds.
GridFinderParams gridParams(const CodeReaderConfig& config);

/// What a site's parameter file (localization.launch params:=FILE) may hold, keyed by nodelet name:
/// each stage's .cfg parameters with their types, its other private parameters, and the keys its
/// launch file sets from launch arguments (an error in the file: the launch overrides them).
ParamSchema pipelineParamSchema();

}  // namespace ground_node_localization
