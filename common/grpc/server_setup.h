// Starting a gRPC server the way every VIPER service does: one listening port (TLS or plaintext,
// per TlsOptions), message size limits, channel arguments, the standard grpc.health.v1 service
// (what Kubernetes' gRPC probes call), then BuildAndStart and the bound port.
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "common/tls_options.h"
#include "grpcpp/server.h"

namespace viper {

struct GrpcServerSetup {
  std::string name = "gRPC server";      // for the start-up line that says what the port speaks
  std::string address;                   // host:port; port 0 picks a free one
  TlsOptions tls;                        // off: plaintext
  std::vector<grpc::Service*> services;  // registered in this order; must outlive the server
  std::optional<int> max_receive_message_bytes;  // unset: gRPC's default
  std::optional<int> max_send_message_bytes;
  // Sets GRPC_ARG_ALLOW_REUSEPORT to 0: without it a second server on the same port would start
  // silently and share the traffic. false leaves gRPC's default (reuse allowed on Linux).
  bool exclusive_port = true;
  std::vector<std::pair<std::string, int>> int_channel_args;  // added in this order
  // > 0: the server uses at most this many threads (a grpc::ResourceQuota named quota_name).
  int max_threads = 0;
  std::string quota_name;
};

struct StartedGrpcServer {
  std::unique_ptr<grpc::Server> server;
  int port = 0;  // the port bound, never 0
};

// Builds and starts the server and prints "<name>: <transport>" on stderr; INVALID_ARGUMENT naming
// the file when a TLS file is unusable, UNAVAILABLE "cannot listen on '<address>'" when it does not
// start or binds no port.
absl::StatusOr<StartedGrpcServer> StartGrpcServer(const GrpcServerSetup& setup);

}  // namespace viper
