// Client of EnvService behind the same batched API as LocalEnvBatch: one session on a server,
// plain C++ items and observations in, absl::Status out (gRPC code and message kept).
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "common/grpc/tls.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "env/env_observation.h"
#include "grpcpp/channel.h"
#include "grpcpp/support/status.h"
#include "proto/env.grpc.pb.h"

namespace viper::env {

struct RemoteEnvOptions {
  std::string session_id;                       // 1..64 printable ASCII characters, no spaces
  std::string auth_token;                       // empty: no authorization metadata
  absl::Duration deadline = absl::Seconds(30);  // per call
  // Names the TLS problem when a call fails UNAVAILABLE because of one; null: not asked.
  std::shared_ptr<TlsDiagnoser> tls_diagnoser;
};

// A channel to `target` (TLS per `security`) that accepts responses up to
// `max_receive_message_bytes` (gRPC's client default of 4 MiB is less than a batch of rendered
// frames).
std::shared_ptr<grpc::Channel> CreateEnvChannel(
    const std::string& target, const ChannelSecurity& security = ChannelSecurity::Plaintext(),
    int max_receive_message_bytes = 64 << 20);

// grpc::Status -> absl::Status with the same code and message.
absl::Status FromGrpcStatus(const grpc::Status& status);

// Thread-safe; calls of one session are executed in order by the server.
class RemoteEnvClient final : public BatchedEnv {
 public:
  RemoteEnvClient(std::shared_ptr<grpc::Channel> channel, RemoteEnvOptions options);

  const RemoteEnvOptions& options() const { return options_; }

  absl::StatusOr<std::vector<EnvObservation>> Reset(
      const std::vector<EnvResetItem>& items) override;
  absl::StatusOr<std::vector<EnvObservation>> Step(const std::vector<EnvStepItem>& items) override;
  absl::StatusOr<std::vector<GameInfo>> ListGames(Split split, uint64_t seed) override;
  absl::StatusOr<v1::HealthResponse> Health();

 private:
  void PrepareContext(grpc::ClientContext* context) const;
  // FromGrpcStatus, with the TLS reason when the diagnoser finds one.
  absl::Status Checked(const grpc::Status& status) const;

  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::EnvService::Stub> stub_;
  const RemoteEnvOptions options_;
};

}  // namespace viper::env
