#include "learner/service/learner_server.h"

#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/grpc/grpc_auth.h"
#include "common/grpc/server_setup.h"
#include "common/grpc/tls.h"
#include "common/status_macros.h"
#include "grpcpp/impl/codegen/proto_utils.h"
#include "grpc/grpc.h"
#include "protocol/episode_codec.h"

namespace viper::learner {
namespace {

grpc::Status ToGrpc(const absl::Status& status) {
  if (status.ok()) return grpc::Status::OK;
  // absl and gRPC share the canonical code numbering.
  return grpc::Status(static_cast<grpc::StatusCode>(status.code()), std::string(status.message()));
}

v1::Ack::Status ToProto(AckStatus status) {
  switch (status) {
    case AckStatus::kAccepted:
      return v1::Ack::ACCEPTED;
    case AckStatus::kDuplicate:
      return v1::Ack::DUPLICATE;
    case AckStatus::kRejected:
      return v1::Ack::REJECTED;
  }
  return v1::Ack::REJECTED;
}

absl::Status CheckProtocol(uint32_t version) {
  if (version != protocol::kLearnerProtocolVersion) {
    return absl::InvalidArgumentError(
        absl::StrCat("protocol_version must be ", protocol::kLearnerProtocolVersion, ", got ", version));
  }
  return absl::OkStatus();
}

}  // namespace

absl::Status LearnerServerOptions::Validate() const {
  if (intake == nullptr || publisher == nullptr) {
    return absl::InvalidArgumentError("LearnerServerOptions needs an intake and a publisher");
  }
  if (max_receive_message_bytes < 1024 || max_send_message_bytes < 1024) {
    return absl::InvalidArgumentError("max_receive/send_message_bytes must be >= 1024");
  }
  if (weights_chunk_bytes < 1 || weights_chunk_bytes > protocol::kMaxWeightsChunkBytes) {
    return absl::InvalidArgumentError(
        absl::StrCat("weights_chunk_bytes must be 1..", protocol::kMaxWeightsChunkBytes));
  }
  // A chunk plus its name/shape must fit the send limit, or every stream would fail.
  if (static_cast<size_t>(max_send_message_bytes) < weights_chunk_bytes + 64 * 1024) {
    return absl::InvalidArgumentError(
        "max_send_message_bytes must exceed weights_chunk_bytes by at least 64 KiB");
  }
  if (max_episodes_per_request < 1 || max_watchers < 1) {
    return absl::InvalidArgumentError("max_episodes_per_request and max_watchers must be >= 1");
  }
  if (shutdown_grace < absl::ZeroDuration()) {
    return absl::InvalidArgumentError("shutdown_grace must not be negative");
  }
  // The token travels in a header, where spaces and control characters do not survive.
  if (FindNonTokenByte(auth_token) != absl::string_view::npos) {
    return absl::InvalidArgumentError("auth_token must be printable ASCII without spaces");
  }
  return absl::OkStatus();
}

LearnerServiceImpl::LearnerServiceImpl(const LearnerServerOptions& options)
    : options_(options), broadcaster_(options.publisher, options.weights_chunk_bytes) {}

absl::Status LearnerServiceImpl::DoSubmit(const grpc::ServerContext& context,
                                          const v1::SubmitRequest& request,
                                          v1::SubmitResponse& response) {
  if (absl::Status s = CheckBearerToken(context, options_.auth_token); !s.ok()) return s;
  if (draining_.load()) return absl::UnavailableError("learner is shutting down");
  if (absl::Status s = CheckProtocol(request.protocol_version()); !s.ok()) return s;
  if (request.episodes_size() > options_.max_episodes_per_request) {
    return absl::InvalidArgumentError(absl::StrCat("episodes has ", request.episodes_size(),
                                                   " entries (max ",
                                                   options_.max_episodes_per_request, ")"));
  }
  std::vector<protocol::Episode> episodes;
  episodes.reserve(request.episodes_size());
  for (const v1::Episode& e : request.episodes()) {
    if (episodes.empty() || episodes.back().id.actor_id != e.id().actor_id()) {
      VIPER_RETURN_IF_ERROR(CheckPeerIsActor(context, options_.tls, e.id().actor_id()));
    }
    episodes.push_back(protocol::FromProto(e));
  }
  absl::StatusOr<std::vector<EpisodeAck>> acks = options_.intake->Accept(std::move(episodes));
  if (!acks.ok()) {
    // Nothing of this request was stored: the client must resend, so say "try again".
    return absl::UnavailableError(absl::StrCat("cannot store episodes: ", acks.status().message()));
  }
  response.mutable_acks()->Reserve(static_cast<int>(acks->size()));
  for (EpisodeAck& a : *acks) {
    v1::Ack* out = response.add_acks();
    protocol::ToProto(a.id, out->mutable_id());
    out->set_status(ToProto(a.status));
    if (a.status == AckStatus::kRejected) out->set_reason(std::move(a.reason));
  }
  return absl::OkStatus();
}

grpc::Status LearnerServiceImpl::SubmitEpisodes(grpc::ServerContext* context,
                                                const v1::SubmitRequest* request,
                                                v1::SubmitResponse* response) {
  return ToGrpc(DoSubmit(*context, *request, *response));
}

absl::Status LearnerServiceImpl::CheckWatchRequest(const grpc::CallbackServerContext& context,
                                                   const grpc::ByteBuffer& request,
                                                   v1::WatchRequest* parsed) {
  VIPER_RETURN_IF_ERROR(CheckBearerToken(context, options_.auth_token));
  if (draining_.load()) return absl::UnavailableError("learner is shutting down");
  grpc::ByteBuffer copy(request);  // shares the slices
  if (!grpc::SerializationTraits<v1::WatchRequest>::Deserialize(&copy, parsed).ok()) {
    return absl::InvalidArgumentError("WatchRequest does not parse");
  }
  VIPER_RETURN_IF_ERROR(CheckProtocol(parsed->protocol_version()));
  if (!parsed->actor_id().empty()) {
    VIPER_RETURN_IF_ERROR(protocol::ValidateActorId(parsed->actor_id(), "actor_id"));
    VIPER_RETURN_IF_ERROR(CheckPeerIsActor(context, options_.tls, parsed->actor_id()));
  }
  // Streams are bounded so that a misbehaving fleet cannot grow the learner's memory without end.
  if (watchers_.fetch_add(1) >= options_.max_watchers) {
    watchers_.fetch_sub(1);
    return absl::ResourceExhaustedError(absl::StrCat("too many weight watchers (max ", options_.max_watchers, ")"));
  }
  return absl::OkStatus();
}

namespace {

// A stream refused before it started: ends at once with the refusal.
class RefusedStream : public grpc::ServerWriteReactor<grpc::ByteBuffer> {
 public:
  explicit RefusedStream(const grpc::Status& status) { Finish(status); }
  void OnDone() override { delete this; }
};

}  // namespace

grpc::ServerWriteReactor<grpc::ByteBuffer>* LearnerServiceImpl::WatchWeights(grpc::CallbackServerContext* context,
                                                                            const grpc::ByteBuffer* request) {
  v1::WatchRequest parsed;
  if (absl::Status s = CheckWatchRequest(*context, *request, &parsed); !s.ok()) return new RefusedStream(ToGrpc(s));
  return broadcaster_.Open(context, parsed.have_version(), [this] { watchers_.fetch_sub(1); });
}

grpc::Status LearnerServiceImpl::Health(grpc::ServerContext* context,
                                        const v1::HealthRequest* /*request*/,
                                        v1::HealthResponse* response) {
  if (absl::Status s = CheckBearerToken(*context, options_.auth_token); !s.ok()) return ToGrpc(s);
  const IntakeCounters c = options_.intake->counters();
  response->set_serving(!draining_.load());
  response->set_weights_version(options_.publisher->current_version());
  response->set_episodes_accepted(c.accepted);
  response->set_episodes_duplicate(c.duplicates);
  response->set_episodes_rejected(c.rejected);
  response->set_episodes_pending(c.pending);
  response->set_watchers(watchers_.load());
  return grpc::Status::OK;
}

absl::StatusOr<std::unique_ptr<LearnerServer>> LearnerServer::Start(
    const LearnerServerOptions& options) {
  if (absl::Status s = options.Validate(); !s.ok()) return s;
  std::unique_ptr<LearnerServer> server(new LearnerServer());
  server->options_ = options;
  server->service_ = std::make_unique<LearnerServiceImpl>(options);
  GrpcServerSetup setup;
  setup.name = "learner";
  setup.address = options.address;
  setup.tls = options.tls;
  setup.services = {server->service_.get()};
  setup.max_receive_message_bytes = options.max_receive_message_bytes;
  setup.max_send_message_bytes = options.max_send_message_bytes;
  setup.exclusive_port = false;  // as it always was: port reuse left at gRPC's default
  // Weight watchers send keepalive pings on their idle streams (see actor/learner_client.h);
  // gRPC's default would answer them with GOAWAY "too_many_pings".
  setup.int_channel_args = {{GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_WITHOUT_DATA_MS, 10000},
                            {GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1}};
  absl::StatusOr<StartedGrpcServer> started = StartGrpcServer(setup);
  if (absl::IsInvalidArgument(started.status())) return started.status();  // a TLS file
  if (!started.ok()) {
    // This server's own wording (no quotes around the address).
    return absl::UnavailableError(absl::StrCat("cannot listen on ", options.address));
  }
  server->server_ = std::move(started->server);
  server->port_ = started->port;
  return server;
}

LearnerServer::~LearnerServer() { Shutdown(); }

void LearnerServer::Shutdown() {
  absl::MutexLock lock(&shutdown_mu_);
  if (shut_down_ || server_ == nullptr) return;  // null: Start failed before serving
  shut_down_ = true;
  // Draining first ends the weight streams, which would otherwise keep Shutdown waiting for the
  // whole grace period.
  service_->StartDraining();
  server_->Shutdown(absl::ToChronoTime(absl::Now() + options_.shutdown_grace));
  server_->Wait();
}

absl::StatusOr<std::unique_ptr<LearnerServer>> StartLearnerServer(
    const LearnerServerOptions& options) {
  return LearnerServer::Start(options);
}

}  // namespace viper::learner
