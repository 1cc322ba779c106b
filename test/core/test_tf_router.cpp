// TfRouter: transforms go to the worker whose prefix their child frame carries, nobody else's.
#include <gtest/gtest.h>

#include <stdexcept>

#include "ground_node_localization/tf_router.h"

using ground_node_localization::TfRouter;

TEST(TfRouter, RoutesByTheChildFramesPrefix) {
  const TfRouter router({"worker_01", "worker_07", "worker_12"});
  EXPECT_EQ(router.route("worker_01/vest"), 0);
  EXPECT_EQ(router.route("worker_07/odom"), 1);            // map -> worker_07/odom is worker_07's
  EXPECT_EQ(router.route("worker_12/down_camera_optical"), 2);
  EXPECT_EQ(router.route("/worker_07/vest"), 1);           // tf1-style leading slash
  EXPECT_EQ(router.route("worker_07/sub/frame"), 1);
}

TEST(TfRouter, SharedUnknownAndLookalikeFramesGoNowhere) {
  const TfRouter router({"worker_01", "worker_07"});
  EXPECT_EQ(router.route("map"), -1);
  EXPECT_EQ(router.route("vest"), -1);
  EXPECT_EQ(router.route(""), -1);
  EXPECT_EQ(router.route("/"), -1);
  EXPECT_EQ(router.route("worker_0/vest"), -1);     // a prefix of a name is not the name
  EXPECT_EQ(router.route("worker_077/vest"), -1);
  EXPECT_EQ(router.route("agv_3/base_link"), -1);   // another device's frames
  EXPECT_EQ(router.route("worker_07"), -1);         // no '/': not inside worker_07's tree
}

TEST(TfRouter, RefusesBadLists) {
  EXPECT_THROW(TfRouter({}), std::invalid_argument);
  EXPECT_THROW(TfRouter({"worker_01", "worker_01"}), std::invalid_argument);
  EXPECT_THROW(TfRouter({"worker_01/vest"}), std::invalid_argument);
  EXPECT_THROW(TfRouter({""}), std::invalid_argument);
}
