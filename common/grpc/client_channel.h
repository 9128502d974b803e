// Channel arguments every long-lived VIPER client channel shares: a quick reconnect once the
// server is back (gRPC's default backoff grows to 120 s) and HTTP/2 keepalive pings, so that a
// connection a partition or a vanished host left dead is noticed instead of hanging calls.
#pragma once

#include "absl/time/time.h"
#include <functional>

#include "grpcpp/impl/channel_interface.h"
#include "grpcpp/support/channel_arguments.h"

namespace viper {

struct ClientChannelPolicy {
  absl::Duration max_reconnect_backoff = absl::Seconds(2);
  absl::Duration min_connect_timeout = absl::Seconds(5);  // a TLS handshake must fit in it
  absl::Duration keepalive_time = absl::Seconds(30);  // the server must permit pings this often
  absl::Duration keepalive_timeout = absl::Seconds(10);
  bool ping_without_calls = false;  // also between calls (the server must permit that too)
};

void ApplyClientChannelPolicy(const ClientChannelPolicy& policy, grpc::ChannelArguments* args);

// Waits until `until` (or `stop` returns true, checked every 100 ms) while driving the channel's
// connection attempts. A client that backs off between failed calls must wait this way: after a
// failure gRPC keeps the channel in TRANSIENT_FAILURE and fails calls at once, and its next
// connection attempt only progresses while someone polls the channel. A TCP connect and a TLS
// handshake that nobody polls reach their deadline unfinished and are cut off, over and over.
void WaitPollingChannel(grpc::ChannelInterface* channel, absl::Time until, const std::function<bool()>& stop);

}  // namespace viper
