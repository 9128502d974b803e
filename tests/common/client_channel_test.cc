#include "common/grpc/client_channel.h"

#include <map>
#include <string>

#include "gtest/gtest.h"

namespace viper {
namespace {

std::map<std::string, int> IntArgs(const grpc::ChannelArguments& args) {
  std::map<std::string, int> out;
  const grpc_channel_args c = args.c_channel_args();
  for (size_t i = 0; i < c.num_args; ++i) {
    if (c.args[i].type == GRPC_ARG_INTEGER) out[c.args[i].key] = c.args[i].value.integer;
  }
  return out;
}

TEST(ClientChannelPolicyTest, SetsReconnectBackoffAndKeepalive) {
  grpc::ChannelArguments args;
  ApplyClientChannelPolicy(ClientChannelPolicy{}, &args);
  std::map<std::string, int> got = IntArgs(args);
  EXPECT_EQ(got[GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS], 100);
  EXPECT_EQ(got[GRPC_ARG_MAX_RECONNECT_BACKOFF_MS], 2000);
  // gRPC's minimum connect timeout: a TLS handshake on a loaded host must fit in it.
  EXPECT_EQ(got[GRPC_ARG_MIN_RECONNECT_BACKOFF_MS], 5000);
  EXPECT_EQ(got[GRPC_ARG_KEEPALIVE_TIME_MS], 30000);
  EXPECT_EQ(got[GRPC_ARG_KEEPALIVE_TIMEOUT_MS], 10000);
  EXPECT_EQ(got[GRPC_ARG_HTTP2_MAX_PINGS_WITHOUT_DATA], 0);
  EXPECT_EQ(got.count(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS), 0u);  // off unless asked
}

TEST(ClientChannelPolicyTest, TheCaptionChannelsFasterPingsBetweenCalls) {
  ClientChannelPolicy policy;
  policy.keepalive_time = absl::Seconds(10);
  policy.keepalive_timeout = absl::Seconds(5);
  policy.ping_without_calls = true;
  grpc::ChannelArguments args;
  ApplyClientChannelPolicy(policy, &args);
  std::map<std::string, int> got = IntArgs(args);
  EXPECT_EQ(got[GRPC_ARG_KEEPALIVE_TIME_MS], 10000);
  EXPECT_EQ(got[GRPC_ARG_KEEPALIVE_TIMEOUT_MS], 5000);
  EXPECT_EQ(got[GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS], 1);
}

}  // namespace
}  // namespace viper
