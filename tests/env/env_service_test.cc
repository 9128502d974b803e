// EnvService end to end: in-process server on 127.0.0.1:0, the remote client, LocalEnvBatch and a
// plain HouseholdEnv + Renderer must give byte-identical episodes; malformed requests get clear
// errors and leave the server serving.
#include "env/service/env_service.h"

#include <cstring>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/algorithm/container.h"
#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "common/grpc/grpc_auth.h"
#include "common/hash.h"
#include "env/service/env_batch.h"
#include "env/expert.h"
#include "env/game.h"
#include "env/household_env.h"
#include "env/service/remote_env.h"
#include "env/renderer.h"
#include "env/rollout.h"
#include "gmock/gmock.h"
#include "grpcpp/client_context.h"
#include "grpcpp/server.h"
#include "gtest/gtest.h"

namespace viper::env {
namespace {

using ::testing::HasSubstr;

EnvOptions Options(int image_size, bool render, DataVersion version = DataVersion::k2_1_1) {
  EnvOptions o;
  o.image_size = image_size;
  o.render = render;
  o.data_version = version;
  return o;
}

// Length-prefixed so that ("ab","c") and ("a","bc") hash differently.
void HashBytes(Sha256& h, absl::string_view bytes) {
  const uint64_t n = bytes.size();
  h.Update(&n, sizeof(n));
  h.Update(bytes);
}

void HashObservation(Sha256& h, const EnvObservation& o) {
  HashBytes(h, o.text);
  for (const std::string& c : o.admissible_commands) HashBytes(h, c);
  HashBytes(h, absl::StrCat(o.slot, "|", o.reward, "|", o.done, o.won, o.command_admissible, "|",
                            o.steps, "|", o.goal, "|", o.task_type, "|", o.game_name));
  if (!o.frame.has_value()) {
    HashBytes(h, "no frame");
    return;
  }
  HashBytes(h, absl::StrCat(o.frame->width, "x", o.frame->height));
  HashBytes(h, o.frame->rgb);
  HashBytes(h, o.frame->description);
  for (const RenderedEntity& e : o.frame->entities) {
    HashBytes(h, absl::StrCat(static_cast<int>(e.kind), "|", e.name, "|", e.type, "|", e.box.x, ",",
                              e.box.y, ",", e.box.width, ",", e.box.height, "|",
                              static_cast<int>(e.label)));
  }
}

struct EpisodeDigest {
  std::string sha256;
  bool won = false;
  int steps = 0;
  int frames = 0;
};

// Plays the expert in every reset slot at once, stepping all unfinished slots per call.
std::vector<EpisodeDigest> RunExpertBatch(BatchedEnv& env, const std::vector<EnvResetItem>& items) {
  std::vector<EpisodeDigest> out(items.size());
  absl::StatusOr<std::vector<EnvObservation>> first = env.Reset(items);
  EXPECT_TRUE(first.ok()) << first.status();
  if (!first.ok()) return out;
  std::vector<std::unique_ptr<Sha256>> hashes;
  std::vector<Expert> experts;
  std::vector<bool> done(items.size(), false);
  for (size_t i = 0; i < items.size(); ++i) {
    hashes.push_back(std::make_unique<Sha256>());
    HashObservation(*hashes[i], (*first)[i]);
    out[i].frames += (*first)[i].frame.has_value();
    absl::StatusOr<Expert> expert = Expert::Create((*first)[i].text, items[i].options.data_version);
    EXPECT_TRUE(expert.ok()) << expert.status();
    if (!expert.ok()) return out;
    experts.push_back(*std::move(expert));
  }
  for (int round = 0; round < 2000; ++round) {
    std::vector<EnvStepItem> step;
    std::vector<size_t> which;
    for (size_t i = 0; i < items.size(); ++i) {
      if (done[i]) continue;
      step.push_back({items[i].slot, experts[i].NextAction()});
      which.push_back(i);
    }
    if (step.empty()) break;
    absl::StatusOr<std::vector<EnvObservation>> obs = env.Step(step);
    EXPECT_TRUE(obs.ok()) << obs.status();
    if (!obs.ok()) return out;
    for (size_t k = 0; k < which.size(); ++k) {
      const size_t i = which[k];
      const EnvObservation& o = (*obs)[k];
      EXPECT_EQ(o.slot, items[i].slot);
      experts[i].Observe(step[k].command, o.text);
      HashObservation(*hashes[i], o);
      out[i].frames += o.frame.has_value();
      if (o.done) {
        done[i] = true;
        out[i].won = o.won;
        out[i].steps = o.steps;
      }
    }
  }
  for (size_t i = 0; i < items.size(); ++i) out[i].sha256 = hashes[i]->HexDigest();
  return out;
}

// The same observation built straight from HouseholdEnv + Renderer, without env_batch.cc.
EnvObservation DirectObservation(int slot, HouseholdEnv& env, const Renderer& renderer,
                                 const std::string& text, double reward, bool admissible) {
  EnvObservation o;
  o.slot = slot;
  o.text = text;
  o.admissible_commands = env.AdmissibleCommands();
  o.reward = reward;
  o.done = env.done();
  o.won = env.won();
  o.goal = env.goal();
  o.task_type = std::string(TaskTypeName(env.game().task.type));
  o.game_name = env.game().name;
  o.steps = env.steps();
  o.command_admissible = admissible;
  if (env.options().render) {
    const Frame f = renderer.Render(env);
    EXPECT_TRUE(f.rgb.isContinuous());
    EnvFrame& ef = o.frame.emplace();
    ef.width = f.rgb.cols;
    ef.height = f.rgb.rows;
    ef.rgb.assign(reinterpret_cast<const char*>(f.rgb.data), f.rgb.total() * f.rgb.elemSize());
    ef.description = f.description;
    ef.entities = f.entities;
  }
  return o;
}

EpisodeDigest RunExpertDirect(const EnvResetItem& item) {
  EpisodeDigest out;
  auto set = GameSet::Create(item.split, item.options.seed);
  EXPECT_TRUE(set.ok());
  auto game = set->Generate(item.game_index);
  EXPECT_TRUE(game.ok());
  HouseholdEnv env(item.options);
  Renderer renderer(item.options.image_size);
  Sha256 hash;
  const std::string welcome = env.Reset(*game);
  HashObservation(hash, DirectObservation(item.slot, env, renderer, welcome, 0, false));
  out.frames += item.options.render;
  auto expert = Expert::Create(welcome, item.options.data_version);
  EXPECT_TRUE(expert.ok());
  while (!env.done()) {
    const std::string command = expert->NextAction();
    const StepResult r = env.Step(command);
    const std::string feedback = *r.observation;
    expert->Observe(command, feedback);
    HashObservation(hash,
                    DirectObservation(item.slot, env, renderer, feedback, r.reward, r.admissible));
    out.frames += item.options.render;
  }
  out.won = env.won();
  out.steps = env.steps();
  out.sha256 = hash.HexDigest();
  return out;
}

// One game of each task type, on assorted slots, image sizes and data versions.
std::vector<EnvResetItem> ExpertItems() {
  auto set = GameSet::Create(Split::kTrain, kDefaultGenerationSeed);
  EXPECT_TRUE(set.ok());
  std::vector<EnvResetItem> items;
  for (int t = 0; t < kNumTaskTypes; ++t) {
    // The (t+1)-th game of task type t, so the games are not all the first of their kind.
    int index = -1;
    for (int seen = 0, i = 0; i < set->size() && index < 0; ++i) {
      if (set->task_of(i) == static_cast<TaskType>(t) && seen++ == t) index = i;
    }
    EXPECT_GE(index, 0);
    EnvResetItem item;
    item.slot = 3 * t + 1;
    item.split = Split::kTrain;
    item.game_index = index;
    item.options = Options(t % 3 == 0 ? 96 : 300, true,
                           t % 2 == 0 ? DataVersion::k2_1_1 : DataVersion::k2_1_3);
    items.push_back(item);
  }
  return items;
}

class EnvServiceTest : public ::testing::Test {
 protected:
  void StartServer(EnvServiceOptions options = {}) {
    service_ = std::make_unique<EnvServiceImpl>(options);
    auto server = StartEnvServer("127.0.0.1:0", options, service_.get(), &port_);
    ASSERT_TRUE(server.ok()) << server.status();
    ASSERT_GT(port_, 0);
    server_ = *std::move(server);
    channel_ = CreateEnvChannel(absl::StrCat("127.0.0.1:", port_));
    stub_ = v1::EnvService::NewStub(channel_);
  }
  void TearDown() override {
    if (server_ != nullptr) server_->Shutdown();
  }
  std::unique_ptr<RemoteEnvClient> Client(const std::string& session,
                                          const std::string& token = "") {
    RemoteEnvOptions o;
    o.session_id = session;
    o.auth_token = token;
    o.deadline = absl::Seconds(60);
    return std::make_unique<RemoteEnvClient>(channel_, o);
  }
  grpc::Status RawReset(const v1::ResetRequest& request, v1::ResetResponse* response = nullptr,
                        const std::string& token = "") {
    grpc::ClientContext context;
    AttachBearerToken(&context, token);
    v1::ResetResponse ignored;
    return stub_->Reset(&context, request, response ? response : &ignored);
  }
  grpc::Status RawStep(const v1::StepRequest& request, v1::StepResponse* response = nullptr,
                       const std::string& token = "") {
    grpc::ClientContext context;
    AttachBearerToken(&context, token);
    v1::StepResponse ignored;
    return stub_->Step(&context, request, response ? response : &ignored);
  }

  std::unique_ptr<EnvServiceImpl> service_;
  std::unique_ptr<grpc::Server> server_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::EnvService::Stub> stub_;
  int port_ = 0;
};

v1::ResetRequest ValidReset(const std::string& session, int items = 2) {
  v1::ResetRequest r;
  r.set_protocol_version(kEnvProtocolVersion);
  r.set_session_id(session);
  for (int i = 0; i < items; ++i) {
    v1::ResetItem* item = r.add_items();
    item->set_slot(i);
    item->set_split(i % 2 == 0 ? "train" : "valid_unseen");
    item->set_game_index(i);
    v1::EnvOptions* o = item->mutable_options();
    o->set_episode_cap(30);
    o->set_image_size(64);
    o->set_data_version("2.1.1");
    o->set_seed(kDefaultGenerationSeed);
    o->set_render(i == 0);
  }
  return r;
}

v1::StepRequest ValidStep(const std::string& session, int items = 2) {
  v1::StepRequest r;
  r.set_protocol_version(kEnvProtocolVersion);
  r.set_session_id(session);
  for (int i = 0; i < items; ++i) {
    v1::StepItem* item = r.add_items();
    item->set_slot(i);
    item->set_command("look");
  }
  return r;
}

TEST_F(EnvServiceTest, ExpertEpisodesAreIdenticalRemoteLocalAndDirect) {
  StartServer();
  const std::vector<EnvResetItem> items = ExpertItems();
  auto remote = Client("expert-session");
  LocalEnvBatch local;
  const std::vector<EpisodeDigest> via_remote = RunExpertBatch(*remote, items);
  const std::vector<EpisodeDigest> via_local = RunExpertBatch(local, items);
  int won = 0;
  for (size_t i = 0; i < items.size(); ++i) {
    const EpisodeDigest direct = RunExpertDirect(items[i]);
    SCOPED_TRACE(absl::StrCat("item ", i, " game ", items[i].game_index));
    EXPECT_EQ(via_remote[i].sha256, direct.sha256);
    EXPECT_EQ(via_local[i].sha256, direct.sha256);
    EXPECT_EQ(via_remote[i].won, direct.won);
    EXPECT_EQ(via_remote[i].steps, direct.steps);
    EXPECT_EQ(via_remote[i].frames, direct.steps + 1);  // a frame at reset and after every step
    EXPECT_GT(direct.steps, 0);
    won += direct.won;
  }
  // The expert solves most games; if none were won the episodes would be trivially alike.
  EXPECT_GE(won, 4);
  // A second run from a fresh reset reproduces the first exactly.
  EXPECT_EQ(RunExpertBatch(*remote, items)[0].sha256, via_remote[0].sha256);
}

TEST_F(EnvServiceTest, BatchResetAndStepOverFourSlots) {
  StartServer();
  auto client = Client("four-slots");
  std::vector<EnvResetItem> items;
  const Split splits[] = {Split::kTrain, Split::kValidSeen, Split::kValidUnseen, Split::kTrain};
  for (int i = 0; i < 4; ++i)
    items.push_back({10 + i, splits[i], 5 * i, Options(64 + 32 * i, i != 2)});
  auto reset = client->Reset(items);
  ASSERT_TRUE(reset.ok()) << reset.status();
  ASSERT_EQ(reset->size(), 4u);
  for (int i = 0; i < 4; ++i) {
    const EnvObservation& o = (*reset)[i];
    EXPECT_EQ(o.slot, 10 + i);
    EXPECT_EQ(o.steps, 0);
    EXPECT_FALSE(o.done);
    EXPECT_THAT(o.text, HasSubstr("Welcome"));
    EXPECT_THAT(o.text, HasSubstr(o.goal));
    EXPECT_FALSE(o.admissible_commands.empty());
    EXPECT_FALSE(o.game_name.empty());
    EXPECT_FALSE(o.task_type.empty());
    if (i == 2) {
      EXPECT_FALSE(o.frame.has_value());
    } else {
      ASSERT_TRUE(o.frame.has_value());
      EXPECT_EQ(o.frame->width, 64 + 32 * i);
      EXPECT_EQ(o.frame->height, 64 + 32 * i);
      EXPECT_EQ(o.frame->rgb.size(), size_t(3) * o.frame->width * o.frame->height);
      EXPECT_FALSE(o.frame->description.empty());
      EXPECT_FALSE(o.frame->entities.empty());
    }
  }
  std::vector<EnvStepItem> step;
  for (int i = 0; i < 4; ++i) step.push_back({10 + i, (*reset)[i].admissible_commands[0]});
  auto stepped = client->Step(step);
  ASSERT_TRUE(stepped.ok()) << stepped.status();
  for (int i = 0; i < 4; ++i) {
    EXPECT_EQ((*stepped)[i].slot, 10 + i);
    EXPECT_EQ((*stepped)[i].steps, 1);
    EXPECT_TRUE((*stepped)[i].command_admissible);
  }
  // A subset in another order: answers follow the request, other slots are untouched.
  auto subset = client->Step({{13, "not a command"}, {11, "look"}});
  ASSERT_TRUE(subset.ok()) << subset.status();
  ASSERT_EQ(subset->size(), 2u);
  EXPECT_EQ((*subset)[0].slot, 13);
  EXPECT_EQ((*subset)[0].text, "Nothing happens.");
  EXPECT_FALSE((*subset)[0].command_admissible);
  EXPECT_EQ((*subset)[0].steps, 2);
  EXPECT_EQ((*subset)[1].slot, 11);
  EXPECT_EQ((*subset)[1].steps, 2);
  auto again = client->Step({{10, "look"}, {12, "look"}});
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ((*again)[0].steps, 2);
  EXPECT_EQ((*again)[1].steps, 2);
  EXPECT_EQ(service_->session_count(), 1);
}

TEST_F(EnvServiceTest, MalformedResetsAreInvalidArgumentAndServerKeepsServing) {
  EnvServiceOptions options;
  options.max_batch_items = 8;
  options.max_slots_per_session = 16;
  StartServer(options);
  struct Case {
    const char* name;
    std::function<void(v1::ResetRequest&)> mutate;
    const char* message;
  };
  const std::vector<Case> cases = {
      {"version 0", [](auto& r) { r.set_protocol_version(0); }, "protocol_version 0"},
      {"version 2", [](auto& r) { r.set_protocol_version(2); }, "protocol_version 2"},
      {"empty session", [](auto& r) { r.set_session_id(""); }, "session_id is empty"},
      {"long session", [](auto& r) { r.set_session_id(std::string(65, 'a')); },
       "session_id is 65 characters"},
      {"session with space", [](auto& r) { r.set_session_id("a b"); }, "session_id has character"},
      {"session with control", [](auto& r) { r.set_session_id("a\tb"); }, "session_id has"},
      {"no items", [](auto& r) { r.clear_items(); }, "items is empty"},
      {"too many items", [](auto& r) { r = ValidReset("bad", 9); }, "items has 9 entries (max 8)"},
      {"slot out of range", [](auto& r) { r.mutable_items(1)->set_slot(16); },
       "items[1].slot 16 is out of range (0..15)"},
      {"huge slot", [](auto& r) { r.mutable_items(1)->set_slot(4000000000u); }, "items[1].slot"},
      {"duplicate slot", [](auto& r) { r.mutable_items(1)->set_slot(0); },
       "items[1].slot 0 repeats items[0].slot"},
      {"bad split", [](auto& r) { r.mutable_items(1)->set_split("training"); },
       "items[1].split: unknown split 'training'"},
      {"empty split", [](auto& r) { r.mutable_items(1)->set_split(""); }, "items[1].split"},
      {"negative game", [](auto& r) { r.mutable_items(1)->set_game_index(-1); },
       "items[1].game_index -1 is out of range"},
      {"game too big", [](auto& r) { r.mutable_items(1)->set_game_index(1000000); },
       "items[1].game_index 1000000 is out of range for split valid_unseen"},
      {"no options", [](auto& r) { r.mutable_items(1)->clear_options(); },
       "items[1].options is missing"},
      {"bad data version",
       [](auto& r) { r.mutable_items(1)->mutable_options()->set_data_version("2.2"); },
       "items[1].options.data_version"},
      {"empty data version",
       [](auto& r) { r.mutable_items(0)->mutable_options()->set_data_version(""); },
       "items[0].options.data_version"},
      {"episode cap 0", [](auto& r) { r.mutable_items(1)->mutable_options()->set_episode_cap(0); },
       "items[1].options: episode_cap"},
      {"episode cap 1001",
       [](auto& r) { r.mutable_items(1)->mutable_options()->set_episode_cap(1001); },
       "items[1].options: episode_cap"},
      {"image 31", [](auto& r) { r.mutable_items(1)->mutable_options()->set_image_size(31); },
       "items[1].options: image_size"},
      {"image 4096", [](auto& r) { r.mutable_items(1)->mutable_options()->set_image_size(4096); },
       "items[1].options: image_size"},
      {"negative image", [](auto& r) { r.mutable_items(0)->mutable_options()->set_image_size(-5); },
       "items[0].options: image_size"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    v1::ResetRequest request = ValidReset("bad");
    c.mutate(request);
    const int sessions_before = service_->session_count();
    const grpc::Status status = RawReset(request);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << status.error_message();
    EXPECT_THAT(status.error_message(), HasSubstr(c.message));
    // A rejected request creates no session.
    EXPECT_EQ(service_->session_count(), sessions_before);
    v1::ResetResponse response;
    const grpc::Status ok = RawReset(ValidReset("good"), &response);
    ASSERT_TRUE(ok.ok()) << ok.error_message();
    EXPECT_EQ(response.observations_size(), 2);
    EXPECT_EQ(response.observations(0).frame().rgb().size(), size_t(64 * 64 * 3));
    EXPECT_FALSE(response.observations(1).has_frame());
  }
  EXPECT_EQ(service_->session_count(), 1);
}

TEST_F(EnvServiceTest, MalformedStepsAreInvalidArgumentAndChangeNothing) {
  EnvServiceOptions options;
  options.max_batch_items = 8;
  options.max_slots_per_session = 16;
  StartServer(options);
  ASSERT_TRUE(RawReset(ValidReset("s")).ok());
  struct Case {
    const char* name;
    std::function<void(v1::StepRequest&)> mutate;
    const char* message;
  };
  const std::vector<Case> cases = {
      {"version 0", [](auto& r) { r.set_protocol_version(0); }, "protocol_version 0"},
      {"version 7", [](auto& r) { r.set_protocol_version(7); }, "protocol_version 7"},
      {"empty session", [](auto& r) { r.set_session_id(""); }, "session_id is empty"},
      {"long session", [](auto& r) { r.set_session_id(std::string(100, 's')); },
       "session_id is 100"},
      {"no items", [](auto& r) { r.clear_items(); }, "items is empty"},
      {"too many items", [](auto& r) { r = ValidStep("s", 9); }, "items has 9 entries"},
      {"slot out of range", [](auto& r) { r.mutable_items(1)->set_slot(99); },
       "items[1].slot 99 is out of range"},
      {"duplicate slot", [](auto& r) { r.mutable_items(1)->set_slot(0); },
       "items[1].slot 0 repeats items[0].slot"},
      {"long command", [](auto& r) { r.mutable_items(1)->set_command(std::string(513, 'x')); },
       "items[1].command is 513 bytes (max 512)"},
      {"newline", [](auto& r) { r.mutable_items(1)->set_command("look\n"); },
       "items[1].command has control character 0x0a at byte 4"},
      {"nul", [](auto& r) { r.mutable_items(1)->set_command(std::string("lo\0ok", 5)); },
       "items[1].command has control character 0x00"},
      {"delete", [](auto& r) { r.mutable_items(0)->set_command("\x7f"); },
       "items[0].command has control character 0x7f"},
      // Malformed beats unknown: the request is judged before the session is looked up.
      {"unknown session too",
       [](auto& r) {
         r.set_session_id("nobody");
         r.mutable_items(0)->set_command("\x01");
       },
       "items[0].command"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    v1::StepRequest request = ValidStep("s");
    c.mutate(request);
    const grpc::Status status = RawStep(request);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << status.error_message();
    EXPECT_THAT(status.error_message(), HasSubstr(c.message));
  }
  // No bad request stepped anything, even where its item 0 was fine.
  v1::StepRequest good = ValidStep("s");
  good.mutable_items(1)->set_command(std::string(512, 'x'));  // the longest allowed
  v1::StepResponse response;
  const grpc::Status ok = RawStep(good, &response);
  ASSERT_TRUE(ok.ok()) << ok.error_message();
  ASSERT_EQ(response.observations_size(), 2);
  EXPECT_EQ(response.observations(0).steps(), 1);
  EXPECT_EQ(response.observations(1).steps(), 1);
  EXPECT_EQ(response.observations(1).text(), "Nothing happens.");
}

TEST_F(EnvServiceTest, StepOnSlotNeverResetIsFailedPrecondition) {
  StartServer();
  auto client = Client("fp");
  ASSERT_TRUE(client->Reset({{0, Split::kTrain, 0, Options(64, false)}}).ok());
  auto unknown_slot = client->Step({{0, "look"}, {5, "look"}});
  EXPECT_EQ(unknown_slot.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(unknown_slot.status().message(), HasSubstr("items[1].slot 5 has never been reset"));
  // Slot 0 was not stepped by the failed call.
  auto ok = client->Step({{0, "look"}});
  ASSERT_TRUE(ok.ok()) << ok.status();
  EXPECT_EQ((*ok)[0].steps, 1);
  auto unknown_session = Client("never-seen")->Step({{0, "look"}});
  EXPECT_EQ(unknown_session.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(unknown_session.status().message(), HasSubstr("session 'never-seen' is unknown"));
  EXPECT_EQ(service_->session_count(), 1);
}

TEST_F(EnvServiceTest, AuthTokenIsRequiredWhenConfigured) {
  EnvServiceOptions options;
  options.auth_token = "s3cret-token";
  StartServer(options);
  const std::vector<EnvResetItem> items = {{0, Split::kTrain, 1, Options(64, true)}};
  auto none = Client("auth")->Reset(items);
  EXPECT_EQ(none.status().code(), absl::StatusCode::kUnauthenticated);
  EXPECT_THAT(none.status().message(), HasSubstr("missing"));
  auto wrong = Client("auth", "s3cret-tokem")->Reset(items);
  EXPECT_EQ(wrong.status().code(), absl::StatusCode::kUnauthenticated);
  auto prefix = Client("auth", "s3cret")->Reset(items);
  EXPECT_EQ(prefix.status().code(), absl::StatusCode::kUnauthenticated);
  {
    grpc::ClientContext context;
    context.AddMetadata("authorization", "Basic s3cret-token");
    v1::ResetResponse response;
    EXPECT_EQ(stub_->Reset(&context, ValidReset("auth"), &response).error_code(),
              grpc::StatusCode::UNAUTHENTICATED);
  }
  // Authentication comes before validation: a stranger learns nothing about the request.
  v1::ResetRequest malformed = ValidReset("auth");
  malformed.set_protocol_version(9);
  EXPECT_EQ(RawReset(malformed).error_code(), grpc::StatusCode::UNAUTHENTICATED);
  EXPECT_EQ(service_->session_count(), 0);

  auto right = Client("auth", "s3cret-token");
  auto reset = right->Reset(items);
  ASSERT_TRUE(reset.ok()) << reset.status();
  EXPECT_TRUE(right->Step({{0, "look"}}).ok());
  EXPECT_EQ(Client("auth")->Step({{0, "look"}}).status().code(),
            absl::StatusCode::kUnauthenticated);
  EXPECT_EQ(RawStep(ValidStep("auth", 1), nullptr, "s3cret-token").error_code(),
            grpc::StatusCode::OK);
}

TEST_F(EnvServiceTest, OversizedRequestIsRejectedByMessageLimit) {
  EnvServiceOptions options;
  options.max_receive_message_bytes = 64 << 10;
  StartServer(options);
  ASSERT_TRUE(RawReset(ValidReset("big")).ok());
  v1::StepRequest huge = ValidStep("big");
  huge.mutable_items(0)->set_command(std::string(200 << 10, 'x'));
  const grpc::Status status = RawStep(huge);
  EXPECT_EQ(status.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << status.error_message();
  v1::StepResponse response;
  ASSERT_TRUE(RawStep(ValidStep("big"), &response).ok());
  EXPECT_EQ(response.observations(0).steps(), 1);
}

TEST_F(EnvServiceTest, ResponseOverSendLimitIsRefusedBeforeStepping) {
  EnvServiceOptions options;
  options.max_send_message_bytes = 1 << 20;
  StartServer(options);
  auto client = Client("frames");
  std::vector<EnvResetItem> items;
  for (int i = 0; i < 4; ++i) items.push_back({i, Split::kTrain, i, Options(300, true)});
  auto too_big = client->Reset(items);
  EXPECT_EQ(too_big.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(too_big.status().message(), HasSubstr("fewer items"));
  EXPECT_EQ(service_->session_count(), 0);
  items.resize(2);
  ASSERT_TRUE(client->Reset(items).ok());
}

TEST_F(EnvServiceTest, SessionLimitAndIdleExpiry) {
  EnvServiceOptions options;
  options.max_sessions = 2;
  options.session_idle_timeout = absl::Milliseconds(300);
  StartServer(options);
  const std::vector<EnvResetItem> items = {{0, Split::kTrain, 0, Options(64, false)}};
  ASSERT_TRUE(Client("a")->Reset(items).ok());
  ASSERT_TRUE(Client("b")->Reset(items).ok());
  auto third = Client("c")->Reset(items);
  EXPECT_EQ(third.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(third.status().message(), HasSubstr("max_sessions"));
  // Existing sessions still work at the limit.
  ASSERT_TRUE(Client("a")->Step({{0, "look"}}).ok());
  absl::SleepFor(absl::Milliseconds(700));
  ASSERT_TRUE(Client("c")->Reset(items).ok());  // a and b expired, making room
  EXPECT_EQ(service_->session_count(), 1);
  EXPECT_EQ(Client("a")->Step({{0, "look"}}).status().code(),
            absl::StatusCode::kFailedPrecondition);
}

TEST_F(EnvServiceTest, ConcurrentSessionsMatchLocal) {
  StartServer();
  std::vector<EnvResetItem> items = ExpertItems();
  items.resize(2);
  for (EnvResetItem& item : items) item.options = Options(96, true, item.options.data_version);
  LocalEnvBatch local;
  const std::vector<EpisodeDigest> expected = RunExpertBatch(local, items);
  std::vector<std::vector<EpisodeDigest>> got(4);
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&, t] {
      auto client = Client(absl::StrCat("thread-", t));
      got[t] = RunExpertBatch(*client, items);
    });
  }
  for (std::thread& th : threads) th.join();
  for (int t = 0; t < 4; ++t) {
    for (size_t i = 0; i < items.size(); ++i) EXPECT_EQ(got[t][i].sha256, expected[i].sha256);
  }
  EXPECT_EQ(service_->session_count(), 4);
}

TEST_F(EnvServiceTest, ClientRejectsNegativeSlotAndEmptyBatchIsNoOp) {
  StartServer();
  auto client = Client("neg");
  auto neg = client->Reset({{-1, Split::kTrain, 0, Options(64, false)}});
  EXPECT_EQ(neg.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(neg.status().message(), HasSubstr("items[0].slot -1"));
  auto empty = client->Step({});
  ASSERT_TRUE(empty.ok());
  EXPECT_TRUE(empty->empty());
  EXPECT_EQ(service_->session_count(), 0);
}

TEST_F(EnvServiceTest, DeadlineExceededIsReported) {
  StartServer();
  RemoteEnvOptions o;
  o.session_id = "slow";
  o.deadline = absl::Nanoseconds(1);  // past before the call is sent
  RemoteEnvClient client(channel_, o);
  auto r = client.Reset({{0, Split::kTrain, 0, Options(64, true)}});
  EXPECT_EQ(r.status().code(), absl::StatusCode::kDeadlineExceeded);
}

TEST(LocalEnvBatchTest, ValidatesLikeTheServer) {
  LocalEnvBatch batch(8);
  EXPECT_EQ(batch.Step({{0, "look"}}).status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(batch.Reset({{8, Split::kTrain, 0, Options(64, false)}}).status().message(),
              HasSubstr("items[0].slot 8 is out of range (0..7)"));
  EXPECT_THAT(batch
                  .Reset({{0, Split::kTrain, 0, Options(64, false)},
                          {0, Split::kTrain, 1, Options(64, false)}})
                  .status()
                  .message(),
              HasSubstr("items[1].slot 0 repeats"));
  EnvOptions bad = Options(64, false);
  bad.episode_cap = 0;
  EXPECT_EQ(batch.Reset({{0, Split::kTrain, 0, bad}}).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(batch.num_slots(), 0);

  auto first = batch.Reset({{0, Split::kTrain, 0, Options(64, true)}});
  ASSERT_TRUE(first.ok());
  EXPECT_EQ((*first)[0].frame->width, 64);
  EXPECT_EQ(batch.FrameBytes(0), 64 * 64 * 3);
  // New options on a later reset take effect.
  auto second = batch.Reset({{0, Split::kTrain, 0, Options(96, true)}});
  ASSERT_TRUE(second.ok());
  EXPECT_EQ((*second)[0].frame->width, 96);
  EXPECT_EQ((*second)[0].text, (*first)[0].text);
  auto text_only = batch.Reset({{0, Split::kTrain, 0, Options(96, false)}});
  ASSERT_TRUE(text_only.ok());
  EXPECT_FALSE((*text_only)[0].frame.has_value());
  EXPECT_EQ(batch.FrameBytes(0), 0);
  EXPECT_THAT(batch.Step({{0, "go to\x1b"}}).status().message(),
              HasSubstr("control character 0x1b"));
}

TEST(GrpcStatusTest, ConversionKeepsCodeAndMessage) {
  for (int code = 1; code <= 16; ++code) {
    const absl::Status s(static_cast<absl::StatusCode>(code), absl::StrCat("message ", code));
    const grpc::Status g = ToGrpcStatus(s);
    EXPECT_EQ(static_cast<int>(g.error_code()), code);
    EXPECT_EQ(g.error_message(), absl::StrCat("message ", code));
    EXPECT_EQ(FromGrpcStatus(g), s);
  }
  EXPECT_TRUE(FromGrpcStatus(grpc::Status::OK).ok());
  EXPECT_TRUE(ToGrpcStatus(absl::OkStatus()).ok());
}

TEST(EnvServiceOptionsTest, RejectsBadLimits) {
  EnvServiceOptions o;
  EXPECT_TRUE(o.Validate().ok());
  o.max_sessions = 0;
  EXPECT_FALSE(o.Validate().ok());
  o = {};
  o.auth_token = "has space";
  EXPECT_FALSE(o.Validate().ok());
  o = {};
  o.session_idle_timeout = absl::ZeroDuration();
  EXPECT_FALSE(o.Validate().ok());
  EnvServiceImpl service(o);
  int port = 0;
  EXPECT_FALSE(StartEnvServer("127.0.0.1:0", o, &service, &port).ok());
}

// The expert_action every observation carries is the rule-based expert's next command: playing
// it wins exactly the games RunExpertEpisode wins, in the same number of steps, locally and
// through the service.
TEST_F(EnvServiceTest, ExpertActionPlaysTheExpertsEpisodes) {
  StartServer();
  std::unique_ptr<RemoteEnvClient> remote = Client("expert-action");
  LocalEnvBatch local(8);
  absl::StatusOr<GameSet> set = GameSet::Create(Split::kValidSeen, kDefaultGenerationSeed);
  ASSERT_TRUE(set.ok());
  EnvOptions options;
  options.render = false;
  HouseholdEnv household(options);
  for (BatchedEnv* env : {static_cast<BatchedEnv*>(&local), static_cast<BatchedEnv*>(remote.get())}) {
    int wins = 0;
    for (int g = 0; g < 12; ++g) {
      absl::StatusOr<Game> game = set->Generate(g);
      ASSERT_TRUE(game.ok());
      absl::StatusOr<EpisodeSummary> want = RunExpertEpisode(household, *game, nullptr, {});
      ASSERT_TRUE(want.ok());
      absl::StatusOr<std::vector<EnvObservation>> obs = env->Reset({{5, Split::kValidSeen, g, options}});
      ASSERT_TRUE(obs.ok()) << obs.status();
      EnvObservation o = (*obs)[0];
      while (!o.done) {
        ASSERT_FALSE(o.expert_action.empty()) << "game " << g << " step " << o.steps;
        ASSERT_TRUE(absl::c_linear_search(o.admissible_commands, o.expert_action)) << o.expert_action;
        obs = env->Step({{5, o.expert_action}});
        ASSERT_TRUE(obs.ok()) << obs.status();
        o = (*obs)[0];
      }
      EXPECT_TRUE(o.expert_action.empty());
      EXPECT_EQ(o.won, want->won) << "game " << g;
      EXPECT_EQ(o.steps, want->steps) << "game " << g;
      wins += o.won;
    }
    EXPECT_GT(wins, 6);
  }
}

TEST_F(EnvServiceTest, HealthAndListGamesDescribeTheBuiltinBackend) {
  EnvServiceOptions options;
  options.auth_token = "health-token";
  StartServer(options);
  absl::StatusOr<v1::HealthResponse> unauthenticated = Client("h")->Health();
  EXPECT_EQ(unauthenticated.status().code(), absl::StatusCode::kUnauthenticated);
  std::unique_ptr<RemoteEnvClient> client = Client("h", "health-token");
  absl::StatusOr<v1::HealthResponse> health = client->Health();
  ASSERT_TRUE(health.ok()) << health.status();
  EXPECT_TRUE(health->serving());
  EXPECT_EQ(health->backend(), "builtin");
  EXPECT_EQ(health->splits_size(), kNumSplits);
  absl::StatusOr<std::vector<GameInfo>> games = client->ListGames(Split::kValidUnseen, 7);
  ASSERT_TRUE(games.ok()) << games.status();
  absl::StatusOr<GameSet> set = GameSet::Create(Split::kValidUnseen, 7);
  ASSERT_TRUE(set.ok());
  ASSERT_EQ(static_cast<int>(games->size()), set->size());
  for (int i : {0, set->size() / 2, set->size() - 1}) {
    absl::StatusOr<Game> game = set->Generate(i);
    ASSERT_TRUE(game.ok());
    EXPECT_EQ((*games)[i].name, game->name);
    EXPECT_EQ((*games)[i].task_type, TaskTypeName(game->task.type));
  }
  LocalEnvBatch local(1);
  absl::StatusOr<std::vector<GameInfo>> local_games = local.ListGames(Split::kValidUnseen, 7);
  ASSERT_TRUE(local_games.ok());
  EXPECT_EQ(local_games->size(), games->size());
}

}  // namespace
}  // namespace viper::env
