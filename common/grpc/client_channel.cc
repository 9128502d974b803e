#include "common/grpc/client_channel.h"

#include <algorithm>

#include "absl/time/clock.h"

namespace viper {

void ApplyClientChannelPolicy(const ClientChannelPolicy& policy, grpc::ChannelArguments* args) {
  args->SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, 100);
  // gRPC reads this argument as the shortest time a connection attempt may take, TCP and TLS
  // handshakes included (not as a backoff): at 100 ms, TLS handshakes on a loaded host were cut
  // off again and again. The retries themselves still start 100 ms apart.
  args->SetInt(GRPC_ARG_MIN_RECONNECT_BACKOFF_MS,
               static_cast<int>(absl::ToInt64Milliseconds(policy.min_connect_timeout)));
  args->SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS,
               static_cast<int>(absl::ToInt64Milliseconds(policy.max_reconnect_backoff)));
  args->SetInt(GRPC_ARG_KEEPALIVE_TIME_MS,
               static_cast<int>(absl::ToInt64Milliseconds(policy.keepalive_time)));
  args->SetInt(GRPC_ARG_KEEPALIVE_TIMEOUT_MS,
               static_cast<int>(absl::ToInt64Milliseconds(policy.keepalive_timeout)));
  if (policy.ping_without_calls) args->SetInt(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
  args->SetInt(GRPC_ARG_HTTP2_MAX_PINGS_WITHOUT_DATA, 0);
}

void WaitPollingChannel(grpc::ChannelInterface* channel, absl::Time until, const std::function<bool()>& stop) {
  while (!(stop && stop())) {
    const absl::Time now = absl::Now();
    if (now >= until) return;
    const grpc_connectivity_state state = channel->GetState(/*try_to_connect=*/true);
    channel->WaitForStateChange(state, absl::ToChronoTime(std::min(until, now + absl::Milliseconds(100))));
  }
}

}  // namespace viper
