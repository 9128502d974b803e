#include "env/service/env_service.h"

#include <chrono>
#include <exception>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/grpc/grpc_auth.h"
#include "common/grpc/server_setup.h"
#include "common/status_macros.h"
#include "env/env_options.h"
#include "env/game.h"

namespace viper::env {
namespace {

// Steady clock: a wall-clock jump must not expire every session at once.
int64_t MonotonicNanos() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

// Room for the text parts of one observation (feedback, admissible commands, entity names).
constexpr int64_t kTextBytesPerItem = 16 << 10;

std::string ItemField(int i, absl::string_view field) {
  return absl::StrCat("items[", i, "].", field);
}

// Proto slots are unsigned; range-check before they become ints.
absl::StatusOr<int> ToSlot(uint32_t slot, int max_slots, int i) {
  if (slot >= static_cast<uint32_t>(max_slots)) {
    return absl::InvalidArgumentError(
        absl::StrCat(ItemField(i, "slot"), " ", slot, " is out of range (0..", max_slots - 1, ")"));
  }
  return static_cast<int>(slot);
}

v1::EntityKind ToProtoKind(EntityKind kind) {
  switch (kind) {
    case EntityKind::kObject:
      return v1::ENTITY_KIND_OBJECT;
    case EntityKind::kHeldObject:
      return v1::ENTITY_KIND_HELD_OBJECT;
    case EntityKind::kReceptacle:
      return v1::ENTITY_KIND_RECEPTACLE;
    case EntityKind::kLamp:
      return v1::ENTITY_KIND_LAMP;
  }
  return v1::ENTITY_KIND_OBJECT;
}

void ToProto(EnvObservation&& obs, v1::Observation* out) {
  out->set_slot(static_cast<uint32_t>(obs.slot));
  out->set_text(std::move(obs.text));
  for (std::string& c : obs.admissible_commands) out->add_admissible_commands(std::move(c));
  out->set_reward(obs.reward);
  out->set_done(obs.done);
  out->set_won(obs.won);
  out->set_goal(std::move(obs.goal));
  out->set_task_type(std::move(obs.task_type));
  out->set_game_name(std::move(obs.game_name));
  out->set_steps(obs.steps);
  out->set_command_admissible(obs.command_admissible);
  out->set_expert_action(std::move(obs.expert_action));
  if (!obs.frame.has_value()) return;
  EnvFrame& frame = *obs.frame;
  v1::Frame* f = out->mutable_frame();
  f->set_width(frame.width);
  f->set_height(frame.height);
  f->set_rgb(std::move(frame.rgb));
  f->set_description(std::move(frame.description));
  for (const RenderedEntity& e : frame.entities) {
    v1::Entity* pe = f->add_entities();
    pe->set_kind(ToProtoKind(e.kind));
    pe->set_name(e.name);
    pe->set_type(e.type);
    pe->set_x(e.box.x);
    pe->set_y(e.box.y);
    pe->set_w(e.box.width);
    pe->set_h(e.box.height);
    pe->set_label(e.label);
  }
}

}  // namespace

absl::Status EnvServiceOptions::Validate() const {
  if (max_sessions < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_sessions must be >= 1, got ", max_sessions));
  }
  if (max_slots_per_session < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_slots_per_session must be >= 1, got ", max_slots_per_session));
  }
  if (max_batch_items < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_batch_items must be >= 1, got ", max_batch_items));
  }
  if (session_idle_timeout <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError("session_idle_timeout must be positive");
  }
  if (max_receive_message_bytes < 1024 || max_send_message_bytes < 1024) {
    return absl::InvalidArgumentError("max_receive/send_message_bytes must be >= 1024");
  }
  // The token travels in a header, where spaces and control characters do not survive.
  return CheckPrintableToken(auth_token, "auth_token");
}

grpc::Status ToGrpcStatus(const absl::Status& status) {
  if (status.ok()) return grpc::Status::OK;
  // absl and gRPC share the canonical code numbering.
  return grpc::Status(static_cast<grpc::StatusCode>(status.code()), std::string(status.message()));
}

class EnvServiceImpl::SessionUse {
 public:
  explicit SessionUse(std::shared_ptr<Session> session) : session_(std::move(session)) {}
  ~SessionUse() {
    session_->last_used_ns.store(MonotonicNanos());
    session_->in_flight.fetch_sub(1);
  }
  SessionUse(const SessionUse&) = delete;
  SessionUse& operator=(const SessionUse&) = delete;
  Session& operator*() const { return *session_; }
  Session* operator->() const { return session_.get(); }

 private:
  std::shared_ptr<Session> session_;
};

EnvServiceImpl::EnvServiceImpl(EnvServiceOptions options) : options_(std::move(options)) {}

int EnvServiceImpl::session_count() const {
  absl::MutexLock lock(&mu_);
  return static_cast<int>(sessions_.size());
}

grpc::Status EnvServiceImpl::Reset(grpc::ServerContext* context, const v1::ResetRequest* request,
                                   v1::ResetResponse* response) {
  // gRPC's sync server does not catch exceptions; one escaping would end the process.
  try {
    return ToGrpcStatus(DoReset(*context, *request, *response));
  } catch (const std::exception& e) {
    response->Clear();
    return grpc::Status(grpc::StatusCode::INTERNAL, absl::StrCat("Reset failed: ", e.what()));
  }
}

grpc::Status EnvServiceImpl::Step(grpc::ServerContext* context, const v1::StepRequest* request,
                                  v1::StepResponse* response) {
  try {
    return ToGrpcStatus(DoStep(*context, *request, *response));
  } catch (const std::exception& e) {
    response->Clear();
    return grpc::Status(grpc::StatusCode::INTERNAL, absl::StrCat("Step failed: ", e.what()));
  }
}

grpc::Status EnvServiceImpl::Health(grpc::ServerContext* context, const v1::HealthRequest*,
                                    v1::HealthResponse* response) {
  if (absl::Status s = CheckBearerToken(*context, options_.auth_token); !s.ok()) {
    return ToGrpcStatus(s);
  }
  response->set_serving(true);
  response->set_backend("builtin");
  response->set_protocol_version(kEnvProtocolVersion);
  response->set_sessions(session_count());
  for (int s = 0; s < kNumSplits; ++s) {
    response->add_splits(std::string(SplitName(static_cast<Split>(s))));
  }
  return grpc::Status::OK;
}

grpc::Status EnvServiceImpl::ListGames(grpc::ServerContext* context,
                                       const v1::ListGamesRequest* request,
                                       v1::ListGamesResponse* response) {
  if (absl::Status s = CheckBearerToken(*context, options_.auth_token); !s.ok()) {
    return ToGrpcStatus(s);
  }
  if (request->protocol_version() != kEnvProtocolVersion) {
    return ToGrpcStatus(absl::InvalidArgumentError(
        absl::StrCat("protocol_version ", request->protocol_version(),
                     " is not supported (this server speaks ", kEnvProtocolVersion, ")")));
  }
  absl::StatusOr<Split> split = ParseSplit(request->split());
  if (!split.ok()) {
    return ToGrpcStatus(
        absl::InvalidArgumentError(absl::StrCat("split: ", split.status().message())));
  }
  absl::StatusOr<std::vector<GameInfo>> games = ListBuiltinGames(*split, request->seed());
  if (!games.ok()) return ToGrpcStatus(games.status());
  for (GameInfo& g : *games) {
    v1::GameInfo* out = response->add_games();
    out->set_name(std::move(g.name));
    out->set_task_type(std::move(g.task_type));
  }
  return grpc::Status::OK;
}

absl::Status EnvServiceImpl::CheckCommon(const grpc::ServerContext& context,
                                         uint32_t protocol_version, const std::string& session_id,
                                         int num_items) const {
  // Authentication first, so an unauthenticated caller learns nothing from validation messages.
  VIPER_RETURN_IF_ERROR(CheckBearerToken(context, options_.auth_token));
  if (protocol_version != kEnvProtocolVersion) {
    return absl::InvalidArgumentError(absl::StrCat("protocol_version ", protocol_version,
                                                   " is not supported (this server speaks ",
                                                   kEnvProtocolVersion, ")"));
  }
  if (session_id.empty()) return absl::InvalidArgumentError("session_id is empty");
  if (session_id.size() > kMaxSessionIdLength) {
    return absl::InvalidArgumentError(absl::StrCat("session_id is ", session_id.size(),
                                                   " characters (max ", kMaxSessionIdLength, ")"));
  }
  VIPER_RETURN_IF_ERROR(CheckPrintableToken(session_id, "session_id"));
  if (num_items == 0) return absl::InvalidArgumentError("items is empty");
  if (num_items > options_.max_batch_items) {
    return absl::InvalidArgumentError(
        absl::StrCat("items has ", num_items, " entries (max ", options_.max_batch_items, ")"));
  }
  return absl::OkStatus();
}

// Refusing up front beats stepping the envs and then failing to send what happened.
absl::Status EnvServiceImpl::CheckResponseSize(int64_t frame_bytes, int num_items) const {
  const int64_t estimate = frame_bytes + kTextBytesPerItem * num_items;
  if (estimate > options_.max_send_message_bytes) {
    return absl::ResourceExhaustedError(
        absl::StrCat("the response would take about ", estimate,
                     " bytes, over the server's limit of ", options_.max_send_message_bytes,
                     "; send fewer items per call or use a smaller image_size"));
  }
  return absl::OkStatus();
}

void EnvServiceImpl::ExpireIdleSessions(int64_t now_ns) {
  const int64_t timeout_ns = absl::ToInt64Nanoseconds(options_.session_idle_timeout);
  for (auto it = sessions_.begin(); it != sessions_.end();) {
    const Session& s = *it->second;
    if (s.in_flight.load() == 0 && now_ns - s.last_used_ns.load() > timeout_ns) {
      sessions_.erase(it++);
    } else {
      ++it;
    }
  }
}

absl::StatusOr<std::shared_ptr<EnvServiceImpl::Session>> EnvServiceImpl::FindSession(
    const std::string& id, bool create) {
  const int64_t now = MonotonicNanos();
  absl::MutexLock lock(&mu_);
  ExpireIdleSessions(now);
  auto it = sessions_.find(id);
  if (it == sessions_.end()) {
    if (!create) {
      return absl::FailedPreconditionError(
          absl::StrCat("session '", id, "' is unknown: Reset creates it, and it expires after ",
                       absl::FormatDuration(options_.session_idle_timeout), " without calls"));
    }
    if (static_cast<int>(sessions_.size()) >= options_.max_sessions) {
      return absl::ResourceExhaustedError(absl::StrCat("the server already holds max_sessions (",
                                                       options_.max_sessions, ") sessions"));
    }
    it = sessions_.emplace(id, std::make_shared<Session>(options_.max_slots_per_session)).first;
  }
  Session& session = *it->second;
  // Under mu_, so the sweep cannot drop the session between lookup and use.
  session.in_flight.fetch_add(1);
  session.last_used_ns.store(now);
  return it->second;
}

absl::Status EnvServiceImpl::DoReset(const grpc::ServerContext& context,
                                     const v1::ResetRequest& request, v1::ResetResponse& response) {
  VIPER_RETURN_IF_ERROR(
      CheckCommon(context, request.protocol_version(), request.session_id(), request.items_size()));
  std::vector<EnvResetItem> items(request.items_size());
  int64_t frame_bytes = 0;
  for (int i = 0; i < request.items_size(); ++i) {
    const v1::ResetItem& in = request.items(i);
    EnvResetItem& item = items[i];
    VIPER_ASSIGN_OR_RETURN(item.slot, ToSlot(in.slot(), options_.max_slots_per_session, i));
    absl::StatusOr<Split> split = ParseSplit(in.split());
    if (!split.ok()) {
      return absl::InvalidArgumentError(
          absl::StrCat(ItemField(i, "split"), ": ", split.status().message()));
    }
    item.split = *split;
    item.game_index = in.game_index();
    if (!in.has_options()) {
      return absl::InvalidArgumentError(absl::StrCat(ItemField(i, "options"), " is missing"));
    }
    const v1::EnvOptions& o = in.options();
    item.options.episode_cap = o.episode_cap();
    item.options.image_size = o.image_size();
    absl::StatusOr<DataVersion> version = ParseDataVersion(o.data_version());
    if (!version.ok()) {
      return absl::InvalidArgumentError(
          absl::StrCat(ItemField(i, "options.data_version"), ": ", version.status().message()));
    }
    item.options.data_version = *version;
    item.options.seed = o.seed();
    item.options.render = o.render();
  }
  // Validates the rest (options ranges, game index) without touching any session.
  VIPER_ASSIGN_OR_RETURN(const PreparedReset prepared,
                         LocalEnvBatch::PrepareReset(items, options_.max_slots_per_session));
  for (const EnvResetItem& item : items) {
    if (item.options.render) {
      frame_bytes += int64_t{item.options.image_size} * item.options.image_size * 3;
    }
  }
  VIPER_RETURN_IF_ERROR(CheckResponseSize(frame_bytes, request.items_size()));

  VIPER_ASSIGN_OR_RETURN(std::shared_ptr<Session> found, FindSession(request.session_id(), true));
  const SessionUse session(std::move(found));
  std::vector<EnvObservation> observations;
  {
    absl::MutexLock lock(&session->mu);
    observations = session->batch.Reset(prepared);
  }
  response.mutable_observations()->Reserve(static_cast<int>(observations.size()));
  for (EnvObservation& obs : observations) ToProto(std::move(obs), response.add_observations());
  return absl::OkStatus();
}

absl::Status EnvServiceImpl::DoStep(const grpc::ServerContext& context,
                                    const v1::StepRequest& request, v1::StepResponse& response) {
  VIPER_RETURN_IF_ERROR(
      CheckCommon(context, request.protocol_version(), request.session_id(), request.items_size()));
  std::vector<EnvStepItem> items(request.items_size());
  for (int i = 0; i < request.items_size(); ++i) {
    const v1::StepItem& in = request.items(i);
    VIPER_ASSIGN_OR_RETURN(items[i].slot, ToSlot(in.slot(), options_.max_slots_per_session, i));
    items[i].command = in.command();
  }
  // Malformed items are INVALID_ARGUMENT whether or not the session exists.
  VIPER_RETURN_IF_ERROR(LocalEnvBatch::CheckStepItems(items, options_.max_slots_per_session));

  VIPER_ASSIGN_OR_RETURN(std::shared_ptr<Session> found, FindSession(request.session_id(), false));
  const SessionUse session(std::move(found));
  std::vector<EnvObservation> observations;
  {
    absl::MutexLock lock(&session->mu);
    int64_t frame_bytes = 0;
    for (const EnvStepItem& item : items) frame_bytes += session->batch.FrameBytes(item.slot);
    VIPER_RETURN_IF_ERROR(CheckResponseSize(frame_bytes, request.items_size()));
    VIPER_ASSIGN_OR_RETURN(observations, session->batch.Step(items));
  }
  response.mutable_observations()->Reserve(static_cast<int>(observations.size()));
  for (EnvObservation& obs : observations) ToProto(std::move(obs), response.add_observations());
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<grpc::Server>> StartEnvServer(const std::string& address,
                                                             const EnvServiceOptions& options,
                                                             EnvServiceImpl* service,
                                                             int* bound_port) {
  VIPER_RETURN_IF_ERROR(options.Validate());
  if (service == nullptr) return absl::InvalidArgumentError("StartEnvServer: service is null");
  GrpcServerSetup setup;
  setup.name = "env service";
  setup.address = address;
  setup.tls = options.tls;
  setup.services = {service};
  setup.max_receive_message_bytes = options.max_receive_message_bytes;
  setup.max_send_message_bytes = options.max_send_message_bytes;
  VIPER_ASSIGN_OR_RETURN(StartedGrpcServer started, StartGrpcServer(setup));
  if (bound_port != nullptr) *bound_port = started.port;
  return std::move(started.server);
}

}  // namespace viper::env
