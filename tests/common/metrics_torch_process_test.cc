// The /metrics server must start inside a process that has libtorch (and OpenBLAS, glog) loaded:
// their static TLS exceeds civetweb's fixed worker-thread stack unless the stack floor holds.
#include <torch/torch.h>

#include "common/metrics/metrics.h"
#include "common/metrics/metrics_http_server.h"
#include "gtest/gtest.h"

namespace viper {
namespace {

TEST(MetricsInTorchProcessTest, ServerStarts) {
  // Touch torch so the library is really loaded and initialised in this process.
  EXPECT_EQ(torch::ones({2}).sum().item<float>(), 2.0f);
  MetricsRegistry registry;
  auto server = MetricsHttpServer::Start(&registry, "127.0.0.1:0");
  ASSERT_TRUE(server.ok()) << server.status();
  EXPECT_GT((*server)->port(), 0);
}

}  // namespace
}  // namespace viper
