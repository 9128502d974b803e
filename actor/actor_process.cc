#include "actor/actor_process.h"

#include <chrono>
#include <random>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "actor/learner_client.h"
#include "agent/describer.h"
#include "agent/episode_runner.h"
#include "agent/policy.h"
#include "agent/weights.h"
#include "captioner_service/caption_client.h"
#include "common/metrics/metrics.h"
#include "common/metrics/metrics_http_server.h"
#include "common/random.h"
#include "common/status_macros.h"
#include "env/service/env_batch.h"
#include "env/game.h"
#include "grpcpp/create_channel.h"
#include "grpcpp/security/credentials.h"
#include "models/core/device.h"

namespace viper::actor {

namespace {

// Times every call of the wrapped describer / chooser into a histogram.
class TimedDescriber final : public agent::Describer {
 public:
  TimedDescriber(agent::Describer* inner, Histogram* h) : inner_(inner), h_(h) {}
  absl::StatusOr<std::vector<std::string>> Describe(const std::vector<const env::EnvObservation*>& o) override {
    const auto t0 = std::chrono::steady_clock::now();
    auto r = inner_->Describe(o);
    h_->Observe(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    return r;
  }
  bool needs_frames() const override { return inner_->needs_frames(); }
  std::string name() const override { return inner_->name(); }

 private:
  agent::Describer* inner_;
  Histogram* h_;
};

class TimedChooser final : public agent::ActionChooser {
 public:
  TimedChooser(agent::ActionChooser* inner, Histogram* h) : inner_(inner), h_(h) {}
  absl::StatusOr<std::vector<agent::Choice>> Choose(const std::vector<agent::Decision>& d) override {
    const auto t0 = std::chrono::steady_clock::now();
    auto r = inner_->Choose(d);
    h_->Observe(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    return r;
  }

 private:
  agent::ActionChooser* inner_;
  Histogram* h_;
};

}  // namespace

absl::Status RunActor(const config::RunConfig& c, const ActorProcessOptions& o) {
  auto say = [&](const std::string& s) { if (o.progress) o.progress(s); };
  torch::set_num_threads(c.threads);
  const std::string actor_id = absl::StrCat("actor-", o.index);
  uint64_t incarnation = o.incarnation;
  if (incarnation == 0) {
    std::random_device rd;
    incarnation = MixSeed((static_cast<uint64_t>(rd()) << 32) ^ rd(),
                          std::chrono::system_clock::now().time_since_epoch().count()) | 1;
  }

  MetricsRegistry registry;
  VIPER_ASSIGN_OR_RETURN(auto* steps_f, registry.AddCounter("viper_actor_env_steps_total", "Environment steps."));
  VIPER_ASSIGN_OR_RETURN(auto* episodes_f, registry.AddCounter("viper_actor_episodes_total",
                                                               "Finished episodes by task type and result.", {"task", "won"}));
  VIPER_ASSIGN_OR_RETURN(auto* version_f, registry.AddGauge("viper_actor_policy_version", "LoRA version acting now."));
  VIPER_ASSIGN_OR_RETURN(auto* outbox_f, registry.AddGauge("viper_actor_outbox_episodes", "Episodes not yet acknowledged."));
  VIPER_ASSIGN_OR_RETURN(auto* caption_f, registry.AddHistogram("viper_actor_caption_seconds",
                                                                "One batched describe call (all envs).",
                                                                ExponentialBuckets(0.0005, 2, 16)));
  VIPER_ASSIGN_OR_RETURN(auto* score_f, registry.AddHistogram("viper_actor_scoring_seconds",
                                                              "One batched scoring pass (all envs).",
                                                              ExponentialBuckets(0.0005, 2, 16)));
  std::unique_ptr<MetricsHttpServer> http;
  const int metrics_port = o.metrics_port > 0 ? o.metrics_port
                           : c.actor_metrics_port_base > 0 ? c.actor_metrics_port_base + o.index
                                                           : 0;
  if (metrics_port > 0) {
    VIPER_ASSIGN_OR_RETURN(http, MetricsHttpServer::Start(&registry, absl::StrCat(c.bind_host, ":", metrics_port)));
  }

  agent::PolicyOptions po;
  po.normalisation = c.normalisation == "sum" ? models::ScoreNormalisation::kSum : models::ScoreNormalisation::kTokenMean;
  po.temperature = c.temperature;
  VIPER_ASSIGN_OR_RETURN(po.device, models::ParseAvailableDevice(c.device));
  VIPER_ASSIGN_OR_RETURN(po.dtype, models::ParseDtype(c.dtype));
  VIPER_ASSIGN_OR_RETURN(auto policy, agent::Policy::Load(c.policy_base, c.policy_init, po));

  auto channel = CreateLearnerChannel(absl::StrCat(c.learner_host, ":", c.learner_port));
  WeightWatcherOptions wo;
  wo.auth_token = c.auth_token;
  wo.actor_id = actor_id;
  wo.log = [&](absl::string_view l) { say(absl::StrCat(actor_id, ": ", l)); };
  WeightWatcher watcher(channel, wo);
  EpisodeOutboxOptions oo;
  oo.auth_token = c.auth_token;
  oo.log = wo.log;
  EpisodeOutbox outbox(channel, oo);

  VIPER_ASSIGN_OR_RETURN(auto first, watcher.WaitForVersion(0, absl::Minutes(5)));
  if (first == nullptr) return absl::DeadlineExceededError("no weights from the learner within 5 minutes");
  VIPER_RETURN_IF_ERROR(agent::ApplyWeights(policy.get(), *first));
  int64_t version = first->version;

  std::unique_ptr<captioner_service::CaptionClient> caption_client;
  std::unique_ptr<agent::Describer> base_describer;
  if (c.perception == "caption") {
    captioner_service::CaptionClientOptions co;
    co.auth_token = c.auth_token;
    co.max_retries = 20;
    co.deadline = absl::Seconds(120);
    caption_client = std::make_unique<captioner_service::CaptionClient>(
        grpc::CreateChannel(absl::StrCat(c.captioner_host, ":", c.captioner_port), grpc::InsecureChannelCredentials()), co);
    base_describer = agent::MakeServiceDescriber(caption_client.get(), captioner_service::CaptionSettings());
  } else if (c.perception == "text_oracle") {
    base_describer = agent::MakeTextOracleDescriber();
  } else {
    base_describer = agent::MakeGroundTruthDescriber();
  }
  TimedDescriber describer(base_describer.get(), caption_f->Get());
  agent::PolicyChooser sampler(policy.get(), /*greedy=*/false, MixSeed(c.seed, incarnation));
  TimedChooser chooser(&sampler, score_f->Get());

  VIPER_ASSIGN_OR_RETURN(env::Split split, env::ParseSplit(c.actor_split));
  VIPER_ASSIGN_OR_RETURN(auto games, env::GameSet::Create(split, c.env.seed));
  env::LocalEnvBatch envs(c.envs_per_actor);
  agent::RunnerOptions ro;
  ro.num_envs = c.envs_per_actor;
  ro.env = c.env;
  ro.actor_id = actor_id;
  ro.incarnation = incarnation;
  agent::EpisodeRunner runner(&envs, &describer, &chooser, ro);
  runner.set_policy_version(version);
  version_f->Get()->Set(static_cast<double>(version));
  say(absl::StrFormat("%s: incarnation %d, %d envs, perception %s, acting with version %d", actor_id, incarnation,
                      c.envs_per_actor, c.perception, version));

  Rng rng(MixSeed(c.seed, incarnation));
  int64_t started = 0, won = 0, finished = 0, counted_steps = 0, sent_steps_since_version = 0;
  const int64_t budget = c.ActorStepsPerVersion();
  const auto t0 = std::chrono::steady_clock::now();
  auto stopping = [&] { return o.stop != nullptr && o.stop->load(); };
  absl::Status run = runner.Run(
      [&]() -> std::optional<agent::GameRef> {
        if (stopping() || (o.max_episodes > 0 && started >= o.max_episodes)) return std::nullopt;
        ++started;
        return agent::GameRef{split, static_cast<int>(rng.Uniform(games.size()))};
      },
      [&](protocol::Episode e) -> absl::Status {
        ++finished;
        won += e.won;
        // Only episodes the learner can still use count towards this version's share; with
        // max_policy_lag 0 an episode begun under the previous version does not.
        if (version - e.policy_version <= c.max_policy_lag) sent_steps_since_version += static_cast<int64_t>(e.steps.size());
        episodes_f->WithLabels({e.task_type, e.won ? "true" : "false"})->Increment();
        // Backpressure: a full outbox (learner away) pauses acting instead of dropping episodes.
        while (true) {
          absl::Status s = outbox.Push(std::move(e), absl::Seconds(1));
          if (s.ok()) break;
          if (!absl::IsResourceExhausted(s)) return s;
          if (stopping()) return absl::OkStatus();
        }
        outbox_f->Get()->Set(static_cast<double>(outbox.queued()));
        if (finished % 10 == 0) {
          const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
          say(absl::StrFormat("%s: %d episodes, success %.2f, %.1f steps/s, version %d, outbox %d", actor_id, finished,
                              static_cast<double>(won) / finished, runner.env_steps() / secs, version, outbox.queued()));
        }
        return absl::OkStatus();
      },
      [&]() {
        steps_f->Get()->Increment(static_cast<double>(runner.env_steps() - counted_steps));
        counted_steps = runner.env_steps();
        // Pacing: once this actor has sent its share of steps since the last version, wait for the
        // learner's next one (counting sent steps, not taken ones: the learner only sees finished
        // episodes, so waiting on unfinished ones would stall everybody).
        while (budget > 0 && sent_steps_since_version >= budget && !stopping() &&
               watcher.latest_version() <= version) {
          (void)watcher.WaitForVersion(version + 1, absl::Milliseconds(500));
        }
        if (watcher.latest_version() > version) {
          auto latest = watcher.Latest();
          if (latest != nullptr && latest->version > version) {
            if (absl::Status s = agent::ApplyWeights(policy.get(), *latest); !s.ok()) {
              say(absl::StrCat(actor_id, ": refusing weights version ", latest->version, ": ", s.message()));
            } else {
              version = latest->version;
              sent_steps_since_version = 0;
              runner.set_policy_version(version);
              version_f->Get()->Set(static_cast<double>(version));
            }
          }
        }
        return !stopping();
      });
  (void)outbox.Flush(absl::Seconds(10));
  outbox.Stop();
  watcher.Stop();
  say(absl::StrFormat("%s: stopped after %d episodes (%d env steps)", actor_id, finished, runner.env_steps()));
  return run;
}

}  // namespace viper::actor
