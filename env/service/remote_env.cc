#include "env/service/remote_env.h"

#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "common/grpc/grpc_auth.h"
#include "env/service/env_service.h"
#include "grpcpp/client_context.h"
#include "grpcpp/create_channel.h"
#include "grpcpp/security/credentials.h"
#include "grpcpp/support/channel_arguments.h"

namespace viper::env {
namespace {

absl::StatusOr<EntityKind> FromProtoKind(v1::EntityKind kind) {
  switch (kind) {
    case v1::ENTITY_KIND_OBJECT:
      return EntityKind::kObject;
    case v1::ENTITY_KIND_HELD_OBJECT:
      return EntityKind::kHeldObject;
    case v1::ENTITY_KIND_RECEPTACLE:
      return EntityKind::kReceptacle;
    case v1::ENTITY_KIND_LAMP:
      return EntityKind::kLamp;
    default:
      break;
  }
  return absl::DataLossError(absl::StrCat("server sent unknown entity kind ", kind));
}

// A negative slot would wrap to a huge unsigned one on the wire; say what it was instead.
template <typename Item>
absl::Status CheckSlotsNotNegative(const std::vector<Item>& items) {
  for (size_t i = 0; i < items.size(); ++i) {
    if (items[i].slot < 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("items[", i, "].slot ", items[i].slot, " is negative"));
    }
  }
  return absl::OkStatus();
}

// Moves the observations out of a response, checking they answer the items asked for: a
// mismatch would silently feed one env's observation to another.
template <typename Item>
absl::StatusOr<std::vector<EnvObservation>> FromProto(
    google::protobuf::RepeatedPtrField<v1::Observation>* in, const std::vector<Item>& items) {
  if (in->size() != static_cast<int>(items.size())) {
    return absl::DataLossError(
        absl::StrCat("server sent ", in->size(), " observations for ", items.size(), " items"));
  }
  std::vector<EnvObservation> out(items.size());
  for (int i = 0; i < in->size(); ++i) {
    v1::Observation& p = (*in)[i];
    EnvObservation& obs = out[i];
    if (p.slot() != static_cast<uint32_t>(items[i].slot)) {
      return absl::DataLossError(absl::StrCat("server answered item ", i, " (slot ", items[i].slot,
                                              ") with slot ", p.slot()));
    }
    obs.slot = items[i].slot;
    obs.text = std::move(*p.mutable_text());
    obs.admissible_commands.reserve(p.admissible_commands_size());
    for (std::string& c : *p.mutable_admissible_commands()) {
      obs.admissible_commands.push_back(std::move(c));
    }
    obs.reward = p.reward();
    obs.done = p.done();
    obs.won = p.won();
    obs.goal = std::move(*p.mutable_goal());
    obs.task_type = std::move(*p.mutable_task_type());
    obs.game_name = std::move(*p.mutable_game_name());
    obs.steps = p.steps();
    obs.command_admissible = p.command_admissible();
    obs.expert_action = std::move(*p.mutable_expert_action());
    if (!p.has_frame()) continue;
    v1::Frame& pf = *p.mutable_frame();
    if (pf.width() < 0 || pf.height() < 0 ||
        static_cast<int64_t>(pf.rgb().size()) != int64_t{pf.width()} * pf.height() * 3) {
      return absl::DataLossError(absl::StrCat("server sent a ", pf.width(), "x", pf.height(),
                                              " frame with ", pf.rgb().size(), " bytes for slot ",
                                              obs.slot));
    }
    EnvFrame& frame = obs.frame.emplace();
    frame.width = pf.width();
    frame.height = pf.height();
    frame.rgb = std::move(*pf.mutable_rgb());
    frame.description = std::move(*pf.mutable_description());
    frame.entities.reserve(pf.entities_size());
    for (v1::Entity& pe : *pf.mutable_entities()) {
      RenderedEntity e;
      absl::StatusOr<EntityKind> kind = FromProtoKind(pe.kind());
      if (!kind.ok()) return kind.status();
      if (pe.label() > 255) {
        return absl::DataLossError(absl::StrCat("server sent entity label ", pe.label()));
      }
      e.kind = *kind;
      e.name = std::move(*pe.mutable_name());
      e.type = std::move(*pe.mutable_type());
      e.box = cv::Rect(pe.x(), pe.y(), pe.w(), pe.h());
      e.label = static_cast<uint8_t>(pe.label());
      frame.entities.push_back(std::move(e));
    }
  }
  return out;
}

}  // namespace

std::shared_ptr<grpc::Channel> CreateEnvChannel(const std::string& target,
                                                const ChannelSecurity& security,
                                                int max_receive_message_bytes) {
  grpc::ChannelArguments args;
  security.ApplyTo(&args);
  args.SetMaxReceiveMessageSize(max_receive_message_bytes);
  return grpc::CreateCustomChannel(target, security.credentials(), args);
}

absl::Status FromGrpcStatus(const grpc::Status& status) {
  if (status.ok()) return absl::OkStatus();
  return absl::Status(static_cast<absl::StatusCode>(status.error_code()), status.error_message());
}

RemoteEnvClient::RemoteEnvClient(std::shared_ptr<grpc::Channel> channel, RemoteEnvOptions options)
    : channel_(std::move(channel)),
      stub_(v1::EnvService::NewStub(channel_)),
      options_(std::move(options)) {}

absl::Status RemoteEnvClient::Checked(const grpc::Status& status) const {
  absl::Status s = FromGrpcStatus(status);
  if (s.ok() || options_.tls_diagnoser == nullptr) return s;
  return options_.tls_diagnoser->Refine(s);
}

void RemoteEnvClient::PrepareContext(grpc::ClientContext* context) const {
  // Through absl::Time so sub-millisecond and infinite deadlines convert exactly.
  context->set_deadline(absl::ToChronoTime(absl::Now() + options_.deadline));
  AttachBearerToken(context, options_.auth_token);
}

absl::StatusOr<std::vector<EnvObservation>> RemoteEnvClient::Reset(
    const std::vector<EnvResetItem>& items) {
  // The server rejects empty batches; an empty batch is a no-op here as in LocalEnvBatch.
  if (items.empty()) return std::vector<EnvObservation>();
  if (absl::Status s = CheckSlotsNotNegative(items); !s.ok()) return s;
  v1::ResetRequest request;
  request.set_protocol_version(kEnvProtocolVersion);
  request.set_session_id(options_.session_id);
  request.mutable_items()->Reserve(static_cast<int>(items.size()));
  for (const EnvResetItem& item : items) {
    v1::ResetItem* p = request.add_items();
    p->set_slot(static_cast<uint32_t>(item.slot));
    p->set_split(std::string(SplitName(item.split)));
    p->set_game_index(item.game_index);
    v1::EnvOptions* o = p->mutable_options();
    o->set_episode_cap(item.options.episode_cap);
    o->set_image_size(item.options.image_size);
    o->set_data_version(std::string(DataVersionName(item.options.data_version)));
    o->set_seed(item.options.seed);
    o->set_render(item.options.render);
  }
  grpc::ClientContext context;
  PrepareContext(&context);
  v1::ResetResponse response;
  if (absl::Status s = Checked(stub_->Reset(&context, request, &response)); !s.ok()) {
    return s;
  }
  return FromProto(response.mutable_observations(), items);
}

absl::StatusOr<std::vector<EnvObservation>> RemoteEnvClient::Step(
    const std::vector<EnvStepItem>& items) {
  if (items.empty()) return std::vector<EnvObservation>();
  if (absl::Status s = CheckSlotsNotNegative(items); !s.ok()) return s;
  v1::StepRequest request;
  request.set_protocol_version(kEnvProtocolVersion);
  request.set_session_id(options_.session_id);
  request.mutable_items()->Reserve(static_cast<int>(items.size()));
  for (const EnvStepItem& item : items) {
    v1::StepItem* p = request.add_items();
    p->set_slot(static_cast<uint32_t>(item.slot));
    p->set_command(item.command);
  }
  grpc::ClientContext context;
  PrepareContext(&context);
  v1::StepResponse response;
  if (absl::Status s = Checked(stub_->Step(&context, request, &response)); !s.ok()) {
    return s;
  }
  return FromProto(response.mutable_observations(), items);
}

absl::StatusOr<std::vector<GameInfo>> RemoteEnvClient::ListGames(Split split, uint64_t seed) {
  v1::ListGamesRequest request;
  request.set_protocol_version(kEnvProtocolVersion);
  request.set_split(std::string(SplitName(split)));
  request.set_seed(seed);
  grpc::ClientContext context;
  PrepareContext(&context);
  v1::ListGamesResponse response;
  if (absl::Status s = Checked(stub_->ListGames(&context, request, &response)); !s.ok()) {
    return s;
  }
  std::vector<GameInfo> games;
  games.reserve(response.games_size());
  for (v1::GameInfo& g : *response.mutable_games()) {
    games.push_back({std::move(*g.mutable_name()), std::move(*g.mutable_task_type())});
  }
  return games;
}

absl::StatusOr<v1::HealthResponse> RemoteEnvClient::Health() {
  grpc::ClientContext context;
  PrepareContext(&context);
  v1::HealthResponse response;
  if (absl::Status s = Checked(stub_->Health(&context, v1::HealthRequest(), &response));
      !s.ok()) {
    return s;
  }
  return response;
}

}  // namespace viper::env
