// TLS for VIPER's gRPC servers and clients: credentials made from TlsOptions (files read and
// checked here, errors naming the file), and a diagnoser that turns gRPC's opaque handshake
// failure into the reason (see tls_probe.h).
#pragma once

#include <memory>
#include <string>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "common/tls_options.h"
#include "grpcpp/security/credentials.h"
#include "grpcpp/security/server_credentials.h"
#include "grpcpp/server_context.h"
#include "grpcpp/support/channel_arguments.h"

namespace viper {

// Insecure credentials when TLS is off; otherwise the server's certificate and key (both
// required) and, under mutual TLS, client certificates required and verified against ca_file.
absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> MakeServerCredentials(const TlsOptions& tls);

// One line for a server's start-up log: what it speaks and to whom.
std::string DescribeServerTransport(const TlsOptions& tls, const std::string& address);

// Why a client's call failed, when TLS is why: probes the target at most once per
// `min_interval` (a partition or a restart gives many failures in a row) and keeps the verdict.
class TlsDiagnoser {
 public:
  TlsDiagnoser(std::string target, TlsOptions tls, absl::Duration min_interval = absl::Seconds(10));

  // Empty when the TLS handshake with the target works or the target cannot be reached at all;
  // otherwise "TLS to <target>: <reason>".
  std::string Explain() ABSL_LOCKS_EXCLUDED(mu_);

  // `failure` unchanged unless it is UNAVAILABLE and TLS explains it; then FAILED_PRECONDITION
  // (retrying cannot help) with the reason first and gRPC's message after it.
  absl::Status Refine(const absl::Status& failure);

 private:
  const std::string target_;
  const TlsOptions tls_;
  const absl::Duration min_interval_;
  absl::Mutex mu_;
  absl::Time last_probe_ ABSL_GUARDED_BY(mu_) = absl::InfinitePast();
  std::string last_reason_ ABSL_GUARDED_BY(mu_);
};

// OK unless a TLS handshake with `target` (host:port) shows a TLS problem; then
// FAILED_PRECONDITION "TLS to <target>: <reason>". An unreachable target is OK: it may be starting.
absl::Status PreflightTls(const std::string& target, const TlsOptions& tls);

// Under tls.bind_actor_ids: OK when the calling peer's client certificate names `actor_id` (its
// subject CN or a DNS subjectAltName); otherwise PERMISSION_DENIED naming the actor and the
// names the certificate carries. OK when bind_actor_ids is off.
absl::Status CheckPeerIsActor(const grpc::ServerContextBase& context, const TlsOptions& tls,
                              const std::string& actor_id);

// Credentials for a client's channels, loaded once per process.
class ChannelSecurity {
 public:
  static ChannelSecurity Plaintext();
  // INVALID_ARGUMENT naming the file when a file cannot be read or is not PEM.
  static absl::StatusOr<ChannelSecurity> Load(const TlsOptions& tls);

  const TlsOptions& tls() const { return tls_; }
  std::shared_ptr<grpc::ChannelCredentials> credentials() const { return credentials_; }
  // Sets the expected server name when tls.server_name is given.
  void ApplyTo(grpc::ChannelArguments* args) const;
  std::shared_ptr<TlsDiagnoser> DiagnoserFor(const std::string& target) const;

 private:
  ChannelSecurity(TlsOptions tls, std::shared_ptr<grpc::ChannelCredentials> credentials)
      : tls_(std::move(tls)), credentials_(std::move(credentials)) {}
  TlsOptions tls_;
  std::shared_ptr<grpc::ChannelCredentials> credentials_;
};

}  // namespace viper
