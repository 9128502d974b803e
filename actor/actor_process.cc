#include "actor/actor_process.h"

#include <algorithm>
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
#include "env/game.h"
#include "env/service/env_batch.h"
#include "env/service/env_source.h"
#include "models/core/device.h"

namespace viper::actor {

namespace {

// Times every call of the wrapped describer / chooser into a histogram.
class TimedDescriber final : public agent::Describer {
 public:
  TimedDescriber(agent::Describer* inner, Histogram* h) : inner_(inner), h_(h) {}
  absl::StatusOr<std::vector<std::string>> Describe(
      const std::vector<const env::EnvObservation*>& o) override {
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
  absl::StatusOr<std::vector<agent::Choice>> Choose(
      const std::vector<agent::Decision>& d) override {
    const auto t0 = std::chrono::steady_clock::now();
    auto r = inner_->Choose(d);
    h_->Observe(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    return r;
  }

 private:
  agent::ActionChooser* inner_;
  Histogram* h_;
};

void SayProgress(const ActorProcessOptions& o, const std::string& line) {
  if (o.progress) o.progress(line);
}

// New at every start unless given (so the episode sequence numbers can restart at 0): time and the
// random device, made odd so it is never the 0 that means "draw one".
uint64_t IncarnationOf(const ActorProcessOptions& o) {
  if (o.incarnation != 0) return o.incarnation;
  std::random_device rd;
  return MixSeed((static_cast<uint64_t>(rd()) << 32) ^ rd(),
                 std::chrono::system_clock::now().time_since_epoch().count()) |
         1;
}

// The actor's metric families and the /metrics server that exposes them (null without a port).
struct ActorMetrics {
  MetricsRegistry registry;
  CounterFamily* steps = nullptr;
  CounterFamily* episodes = nullptr;
  GaugeFamily* version = nullptr;
  GaugeFamily* outbox = nullptr;
  HistogramFamily* caption = nullptr;
  HistogramFamily* scoring = nullptr;
  std::unique_ptr<MetricsHttpServer> http;
};

absl::Status RegisterMetrics(ActorMetrics* m) {
  MetricsRegistry& r = m->registry;
  VIPER_ASSIGN_OR_RETURN(m->steps,
                         r.AddCounter("viper_actor_env_steps_total", "Environment steps."));
  VIPER_ASSIGN_OR_RETURN(
      m->episodes, r.AddCounter("viper_actor_episodes_total",
                                "Finished episodes by task type and result.", {"task", "won"}));
  VIPER_ASSIGN_OR_RETURN(m->version,
                         r.AddGauge("viper_actor_policy_version", "LoRA version acting now."));
  VIPER_ASSIGN_OR_RETURN(
      m->outbox, r.AddGauge("viper_actor_outbox_episodes", "Episodes not yet acknowledged."));
  VIPER_ASSIGN_OR_RETURN(m->caption, r.AddHistogram("viper_actor_caption_seconds",
                                                    "One batched describe call (all envs).",
                                                    ExponentialBuckets(0.0005, 2, 16)));
  VIPER_ASSIGN_OR_RETURN(m->scoring, r.AddHistogram("viper_actor_scoring_seconds",
                                                    "One batched scoring pass (all envs).",
                                                    ExponentialBuckets(0.0005, 2, 16)));
  return absl::OkStatus();
}

// On options.metrics_port, else actors.metrics_port_base + index; not at all when neither is set.
absl::Status ServeMetrics(const config::RunConfig& c, const ActorProcessOptions& o,
                          ActorMetrics* m) {
  const int metrics_port = o.metrics_port > 0              ? o.metrics_port
                           : c.actor_metrics_port_base > 0 ? c.actor_metrics_port_base + o.index
                                                           : 0;
  if (metrics_port > 0) {
    VIPER_ASSIGN_OR_RETURN(
        m->http,
        MetricsHttpServer::Start(&m->registry, absl::StrCat(c.bind_host, ":", metrics_port)));
  }
  return absl::OkStatus();
}

// Base + initial LoRA; the learner's weights replace the LoRA before the first step.
absl::StatusOr<std::unique_ptr<agent::Policy>> LoadPolicy(const config::RunConfig& c) {
  agent::PolicyOptions po;
  po.normalisation = c.normalisation == "sum" ? models::ScoreNormalisation::kSum
                                              : models::ScoreNormalisation::kTokenMean;
  po.temperature = c.temperature;
  VIPER_ASSIGN_OR_RETURN(po.device, models::ParseAvailableDevice(c.device));
  VIPER_ASSIGN_OR_RETURN(po.dtype, models::ParseDtype(c.dtype));
  return agent::Policy::Load(c.policy_base, c.policy_init, po);
}

// The two streams to the learner on one channel: weights in, episodes out.
struct LearnerLink {
  using Log = std::function<void(absl::string_view)>;

  LearnerLink(const config::RunConfig& c, const ChannelSecurity& security,
              const std::string& actor_id, const Log& log)
      : target(LearnerTarget(c)),
        channel(CreateLearnerChannel(target, security)),
        watcher(channel, WatcherOptions(c, security.DiagnoserFor(target), actor_id, log)),
        outbox(channel, OutboxOptions(c, security.DiagnoserFor(target), log)) {}

  static std::string LearnerTarget(const config::RunConfig& c) {
    return absl::StrCat(c.learner_host, ":", c.learner_port);
  }

  // Gives the queued episodes up to 10 s to be acknowledged, then ends both streams.
  void Close() {
    (void)outbox.Flush(absl::Seconds(10));
    outbox.Stop();
    watcher.Stop();
  }

  std::string target;
  std::shared_ptr<grpc::Channel> channel;
  WeightWatcher watcher;
  EpisodeOutbox outbox;

 private:
  static WeightWatcherOptions WatcherOptions(const config::RunConfig& c,
                                             std::shared_ptr<TlsDiagnoser> diagnoser,
                                             const std::string& actor_id, const Log& log) {
    WeightWatcherOptions wo;
    wo.auth_token = c.auth_token;
    wo.tls_diagnoser = std::move(diagnoser);
    wo.actor_id = actor_id;
    wo.log = log;
    return wo;
  }
  static EpisodeOutboxOptions OutboxOptions(const config::RunConfig& c,
                                            std::shared_ptr<TlsDiagnoser> diagnoser, const Log& log) {
    EpisodeOutboxOptions oo;
    oo.auth_token = c.auth_token;
    oo.tls_diagnoser = std::move(diagnoser);
    oo.log = log;
    return oo;
  }
};

// Acting starts with the learner's weights, not the initial LoRA: waits up to 5 minutes for the
// first version and applies it to `policy`. nullptr when `stop` is raised first (SIGTERM while
// the learner is unreachable or refuses this actor must still end the process).
absl::StatusOr<std::shared_ptr<const protocol::WeightSet>> WaitForFirstWeights(
    WeightWatcher* watcher, agent::Policy* policy, const std::atomic<bool>* stop) {
  const absl::Time deadline = absl::Now() + absl::Minutes(5);
  std::shared_ptr<const protocol::WeightSet> first;
  while (first == nullptr) {
    if (stop != nullptr && stop->load()) return nullptr;
    absl::StatusOr<std::shared_ptr<const protocol::WeightSet>> got =
        watcher->WaitForVersion(0, std::min(absl::Milliseconds(500), deadline - absl::Now()));
    if (got.ok()) {
      first = *got;
    } else if (!absl::IsDeadlineExceeded(got.status())) {
      return got.status();
    } else if (absl::Now() >= deadline) {
      return absl::DeadlineExceededError(
          "no weights from the learner within 5 minutes (the weights stream lines above say why)");
    }
  }
  VIPER_RETURN_IF_ERROR(agent::ApplyWeights(policy, *first));
  return first;
}

// The describer `c.perception` names, and the captioning client it calls (perception "caption").
struct Perception {
  std::unique_ptr<captioner_service::CaptionClient> caption_client;
  std::unique_ptr<agent::Describer> describer;
};

std::string CaptionerTarget(const config::RunConfig& c) {
  return absl::StrCat(c.captioner_host, ":", c.captioner_port);
}

Perception MakePerception(const config::RunConfig& c, const ChannelSecurity& security) {
  Perception p;
  if (c.perception == "caption") {
    captioner_service::CaptionClientOptions co;
    co.auth_token = c.auth_token;
    co.tls_diagnoser = security.DiagnoserFor(CaptionerTarget(c));
    // A captioner restarting or a partition of minutes is waited out (the deadline bounds it);
    // one attempt that hangs on a dead connection gives up after 20 s and tries again.
    co.max_retries = 1000;
    co.deadline = absl::Minutes(5);
    co.attempt_timeout = absl::Seconds(20);
    p.caption_client = std::make_unique<captioner_service::CaptionClient>(
        captioner_service::CreateCaptionChannel(CaptionerTarget(c), security), co);
    p.describer =
        agent::MakeServiceDescriber(p.caption_client.get(), captioner_service::CaptionSettings());
  } else if (c.perception == "text_oracle") {
    p.describer = agent::MakeTextOracleDescriber();
  } else {
    p.describer = agent::MakeGroundTruthDescriber();
  }
  return p;
}

agent::RunnerOptions RunnerOptionsFor(const config::RunConfig& c, const std::string& actor_id,
                                      uint64_t incarnation) {
  agent::RunnerOptions ro;
  ro.num_envs = c.envs_per_actor;
  ro.env = c.env;
  ro.actor_id = actor_id;
  ro.incarnation = incarnation;
  return ro;
}

// EpisodeRunner::Run's three callbacks and the state they share: which game comes next, where a
// finished episode goes, and what happens between batched steps (step count, pacing, new weights).
class ActingLoop {
 public:
  struct Parts {  // all owned by RunActor
    const config::RunConfig& config;
    const ActorProcessOptions& options;
    const std::string& actor_id;
    agent::Policy* policy;
    agent::PolicyChooser* sampler;
    LearnerLink* learner;
    agent::EpisodeRunner* runner;
    ActorMetrics* metrics;
  };

  // `version`: the one `policy` holds and the runner stamps now.
  ActingLoop(const Parts& parts, env::Split split, int num_games, uint64_t seed, int64_t version)
      : p_(parts),
        split_(split),
        num_games_(num_games),
        rng_(seed),
        version_(version),
        min_usable_version_(version - parts.config.max_policy_lag),
        budget_(parts.config.ActorStepsPerVersion()) {}

  // Until options.max_episodes were started and have finished, options.stop is set, or a callback
  // fails.
  absl::Status Run() {
    t0_ = std::chrono::steady_clock::now();
    if (p_.config.lockstep) return RunLockstep();
    return p_.runner->Run([this] { return NextGame(); },
                          [this](protocol::Episode e) { return OnEpisode(std::move(e)); },
                          [this] { return BetweenSteps(); });
  }

  int64_t finished() const { return finished_; }

 private:
  bool stopping() const { return p_.options.stop != nullptr && p_.options.stop->load(); }

  std::optional<agent::GameRef> NextGame() {
    if (stopping() || (p_.options.max_episodes > 0 && started_ >= p_.options.max_episodes))
      return std::nullopt;
    ++started_;
    return agent::GameRef{split_, static_cast<int>(rng_.Uniform(num_games_))};
  }

  // Lockstep (learner.lockstep): rounds of exactly the actor's share of episodes, each with one
  // version from start to end; between rounds, waits for the version the learner makes of them.
  absl::Status RunLockstep();
  std::optional<agent::GameRef> NextGameOfRound();
  bool BetweenLockstepSteps();
  void CountSteps();  // the runner's new env steps into the steps counter
  // Applies the next version's weights once the learner publishes them (or returns on stop).
  absl::Status WaitForNextVersion();

  absl::Status OnEpisode(protocol::Episode e);
  void LogProgress() const;
  bool BetweenSteps();
  void WaitForStepBudget();
  void RefreshWeights();

  const Parts p_;
  const env::Split split_;
  const int num_games_;
  Rng rng_;  // picks the games
  int64_t version_;
  int64_t started_ = 0, won_ = 0, finished_ = 0, counted_steps_ = 0, sent_steps_since_version_ = 0;
  int64_t started_this_round_ = 0;
  int64_t min_usable_version_ = 0;  // episodes of older versions do not count towards the share
  const int64_t budget_;  // steps to send per version; <= 0: no pacing
  std::chrono::steady_clock::time_point t0_;
};

absl::Status ActingLoop::RunLockstep() {
  while (!stopping() && (p_.options.max_episodes <= 0 || started_ < p_.options.max_episodes)) {
    started_this_round_ = 0;
    // The round's games and samples follow from (seed, actor, version) alone, not from the
    // incarnation: a restarted actor plays the same share of a version again.
    const uint64_t round_seed = MixSeed(p_.config.seed, static_cast<uint64_t>(p_.options.index),
                                        static_cast<uint64_t>(version_));
    rng_ = Rng(MixSeed(round_seed, 1));
    p_.sampler->Reseed(MixSeed(round_seed, 2));
    VIPER_RETURN_IF_ERROR(
        p_.runner->Run([this] { return NextGameOfRound(); },
                       [this](protocol::Episode e) { return OnEpisode(std::move(e)); },
                       [this] { return BetweenLockstepSteps(); }));
    VIPER_RETURN_IF_ERROR(WaitForNextVersion());
  }
  return absl::OkStatus();
}

std::optional<agent::GameRef> ActingLoop::NextGameOfRound() {
  if (started_this_round_ >= p_.config.LockstepShare()) return std::nullopt;
  std::optional<agent::GameRef> game = NextGame();
  if (game.has_value()) ++started_this_round_;
  return game;
}

bool ActingLoop::BetweenLockstepSteps() {
  CountSteps();
  return !stopping();
}

void ActingLoop::CountSteps() {
  p_.metrics->steps->Get()->Increment(static_cast<double>(p_.runner->env_steps() - counted_steps_));
  counted_steps_ = p_.runner->env_steps();
}

absl::Status ActingLoop::WaitForNextVersion() {
  WeightWatcher& watcher = p_.learner->watcher;
  while (!stopping()) {
    if (watcher.latest_version() > version_) {
      const int64_t before = version_;
      RefreshWeights();
      if (version_ > before) return absl::OkStatus();
      // Acting on with the old weights would only make episodes the learner cannot use.
      return absl::FailedPreconditionError(absl::StrCat(
          "lockstep: the learner's weights version ", watcher.latest_version(),
          " did not apply (see the line above); this actor cannot play its share of it"));
    }
    (void)watcher.WaitForVersion(version_ + 1, absl::Milliseconds(500));
  }
  return absl::OkStatus();
}

absl::Status ActingLoop::OnEpisode(protocol::Episode e) {
  ++finished_;
  won_ += e.won;
  // Only episodes the learner can still use count towards this version's share; with
  // max_policy_lag 0 an episode begun under the previous version does not.
  if (e.policy_version >= min_usable_version_) {
    sent_steps_since_version_ += static_cast<int64_t>(e.steps.size());
  }
  p_.metrics->episodes->WithLabels({e.task_type, e.won ? "true" : "false"})->Increment();
  // Backpressure: a full outbox (learner away) pauses acting instead of dropping episodes. Each
  // try pushes a copy: Push takes its episode by value, so a refused one is gone.
  while (true) {
    absl::Status s = p_.learner->outbox.Push(e, absl::Seconds(1));
    if (s.ok()) break;
    if (!absl::IsResourceExhausted(s)) return s;
    if (stopping()) return absl::OkStatus();
  }
  p_.metrics->outbox->Get()->Set(static_cast<double>(p_.learner->outbox.queued()));
  if (finished_ % 10 == 0) LogProgress();
  return absl::OkStatus();
}

void ActingLoop::LogProgress() const {
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0_).count();
  SayProgress(
      p_.options,
      absl::StrFormat("%s: %d episodes, success %.2f, %.1f steps/s, version %d, outbox %d",
                      p_.actor_id, finished_, static_cast<double>(won_) / finished_,
                      p_.runner->env_steps() / secs, version_, p_.learner->outbox.queued()));
}

bool ActingLoop::BetweenSteps() {
  CountSteps();
  WaitForStepBudget();
  RefreshWeights();
  return !stopping();
}

void ActingLoop::WaitForStepBudget() {
  // Pacing: once this actor has sent its share of steps since the last version, wait for the
  // learner's next one (counting sent steps, not taken ones: the learner only sees finished
  // episodes, so waiting on unfinished ones would stall everybody).
  WeightWatcher& watcher = p_.learner->watcher;
  while (budget_ > 0 && sent_steps_since_version_ >= budget_ && !stopping() &&
         watcher.latest_version() <= version_) {
    (void)watcher.WaitForVersion(version_ + 1, absl::Milliseconds(500));
  }
}

// Swaps in the newest weights, if newer than the acting ones; weights that fail to apply are
// logged and skipped, and acting goes on with the current ones.
void ActingLoop::RefreshWeights() {
  WeightWatcher& watcher = p_.learner->watcher;
  if (watcher.latest_version() <= version_) return;
  auto latest = watcher.Latest();
  if (latest == nullptr || latest->version <= version_) return;
  if (absl::Status s = agent::ApplyWeights(p_.policy, *latest); !s.ok()) {
    SayProgress(p_.options, absl::StrCat(p_.actor_id, ": refusing weights version ",
                                         latest->version, ": ", s.message()));
    return;
  }
  // The learner says which episodes it can still use (above the lag limit, and none of versions
  // it lost in a crash); the ones it cannot do not count towards this actor's share.
  min_usable_version_ = std::max(latest->version - p_.config.max_policy_lag,
                                 latest->oldest_usable_version);
  version_ = latest->version;
  sent_steps_since_version_ = 0;
  p_.runner->set_policy_version(version_);
  p_.metrics->version->Get()->Set(static_cast<double>(version_));
}

}  // namespace

absl::Status RunActor(const config::RunConfig& c, const ActorProcessOptions& o) {
  KeepFreedReceiveBuffers();
  torch::set_num_threads(c.threads);
  const std::string actor_id = absl::StrCat("actor-", o.index);
  const uint64_t incarnation = IncarnationOf(o);
  ActorMetrics metrics;
  VIPER_RETURN_IF_ERROR(RegisterMetrics(&metrics));
  VIPER_RETURN_IF_ERROR(ServeMetrics(c, o, &metrics));
  VIPER_ASSIGN_OR_RETURN(auto policy, LoadPolicy(c));
  // A certificate problem ends the actor at once, with its reason, instead of retrying forever.
  VIPER_ASSIGN_OR_RETURN(const ChannelSecurity security, ChannelSecurity::Load(c.tls));
  VIPER_RETURN_IF_ERROR(PreflightTls(LearnerLink::LearnerTarget(c), c.tls));
  if (c.perception == "caption") VIPER_RETURN_IF_ERROR(PreflightTls(CaptionerTarget(c), c.tls));
  LearnerLink learner(c, security, actor_id, [&](absl::string_view l) {
    SayProgress(o, absl::StrCat(actor_id, ": ", l));
  });
  VIPER_ASSIGN_OR_RETURN(auto first, WaitForFirstWeights(&learner.watcher, policy.get(), o.stop));
  if (first == nullptr) return absl::OkStatus();  // stopped before acting
  const int64_t version = first->version;

  Perception perception = MakePerception(c, security);
  TimedDescriber describer(perception.describer.get(), metrics.caption->Get());
  agent::PolicyChooser sampler(policy.get(), /*greedy=*/false, MixSeed(c.seed, incarnation));
  TimedChooser chooser(&sampler, metrics.scoring->Get());
  VIPER_ASSIGN_OR_RETURN(env::Split split, env::ParseSplit(c.actor_split));
  // The run config's env: section names the environments (built-in, real game files, or an
  // EnvService such as ALFWorld's own engine).
  VIPER_ASSIGN_OR_RETURN(
      std::unique_ptr<env::BatchedEnv> envs,
      env::OpenEnvs(c.env.source, c.envs_per_actor, absl::StrCat(actor_id, "-", incarnation)));
  VIPER_ASSIGN_OR_RETURN(std::vector<env::GameInfo> games, envs->ListGames(split, c.env.seed));
  agent::EpisodeRunner runner(envs.get(), &describer, &chooser,
                              RunnerOptionsFor(c, actor_id, incarnation));
  runner.set_policy_version(version);
  metrics.version->Get()->Set(static_cast<double>(version));
  SayProgress(o,
              absl::StrFormat("%s: incarnation %d, %d envs, perception %s, acting with version %d",
                              actor_id, incarnation, c.envs_per_actor, c.perception, version));

  ActingLoop loop({c, o, actor_id, policy.get(), &sampler, &learner, &runner, &metrics}, split,
                  static_cast<int>(games.size()), MixSeed(c.seed, incarnation), version);
  absl::Status run = loop.Run();
  learner.Close();
  SayProgress(o, absl::StrFormat("%s: stopped after %d episodes (%d env steps)", actor_id,
                                 loop.finished(), runner.env_steps()));
  return run;
}

}  // namespace viper::actor
