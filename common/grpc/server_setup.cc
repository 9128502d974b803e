#include "common/grpc/server_setup.h"

#include <cstdio>

#include "absl/strings/str_cat.h"
#include "common/grpc/tls.h"
#include "grpcpp/health_check_service_interface.h"
#include "grpcpp/resource_quota.h"
#include "grpcpp/security/server_credentials.h"
#include "grpcpp/server_builder.h"

namespace viper {

absl::StatusOr<StartedGrpcServer> StartGrpcServer(const GrpcServerSetup& setup) {
  absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> credentials = MakeServerCredentials(setup.tls);
  if (!credentials.ok()) return credentials.status();
  // Process-wide and read when a builder is made: every server then answers
  // grpc.health.v1.Health/Check with SERVING once it runs.
  grpc::EnableDefaultHealthCheckService(true);
  StartedGrpcServer started;
  grpc::ServerBuilder builder;
  builder.AddListeningPort(setup.address, *credentials, &started.port);
  if (setup.exclusive_port) builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  if (setup.max_receive_message_bytes) {
    builder.SetMaxReceiveMessageSize(*setup.max_receive_message_bytes);
  }
  if (setup.max_send_message_bytes) builder.SetMaxSendMessageSize(*setup.max_send_message_bytes);
  for (const auto& [name, value] : setup.int_channel_args) builder.AddChannelArgument(name, value);
  if (setup.max_threads > 0) {
    // The builder takes its own reference; the quota object may go once it is set.
    grpc::ResourceQuota quota(setup.quota_name);
    quota.SetMaxThreads(setup.max_threads);
    builder.SetResourceQuota(quota);
  }
  for (grpc::Service* service : setup.services) builder.RegisterService(service);
  started.server = builder.BuildAndStart();
  if (started.server == nullptr || started.port == 0) {
    return absl::UnavailableError(absl::StrCat("cannot listen on '", setup.address, "'"));
  }
  std::fprintf(stderr, "%s: %s\n", setup.name.c_str(), DescribeServerTransport(setup.tls, absl::StrCat(setup.address.substr(0, setup.address.rfind(':')), ":", started.port)).c_str());
  return started;
}

}  // namespace viper
