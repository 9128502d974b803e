#include "learner/learner_process.h"

#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "agent/policy.h"
#include "agent/weights.h"
#include "common/file_io.h"
#include "common/metrics/metrics.h"
#include "common/metrics/metrics_http_server.h"
#include "common/random.h"
#include "common/status_macros.h"
#include "learner/checkpoint.h"
#include "learner/collective.h"
#include "protocol/episode_codec.h"
#include "learner/service/episode_intake.h"
#include "learner/service/learner_server.h"
#include "learner/metrics_csv.h"
#include "learner/ppo.h"
#include "learner/service/weight_publisher.h"
#include "models/core/device.h"

namespace viper::learner {

namespace fs = std::filesystem;

namespace {

constexpr char kLedgerFile[] = "episodes_used.tsv";

std::string SerializeBatch(const std::vector<protocol::Episode>& episodes, uint64_t seed) {
  protocol::v1::SubmitRequest r;
  r.set_protocol_version(protocol::kLearnerProtocolVersion);
  for (const auto& e : episodes) protocol::ToProto(e, r.add_episodes());
  std::string out(sizeof(seed), '\0');
  std::memcpy(out.data(), &seed, sizeof(seed));  // the minibatch shuffle seed leads
  return out + r.SerializeAsString();
}

struct LearnerMetrics {
  Counter* updates = nullptr;
  Gauge* version = nullptr;
  Counter* used = nullptr;
  Counter* stale = nullptr;
  Counter* lost = nullptr;
  Counter* env_steps = nullptr;
  Counter* bytes_published = nullptr;
  HistogramFamily* lag = nullptr;
  HistogramFamily* update_seconds = nullptr;
  GaugeFamily* ppo = nullptr;
  CounterFamily* episodes_by_task = nullptr;

  static absl::StatusOr<LearnerMetrics> Register(MetricsRegistry& r) {
    LearnerMetrics m;
    VIPER_ASSIGN_OR_RETURN(auto* updates,
                           r.AddCounter("viper_learner_updates_total", "PPO updates made."));
    m.updates = updates->Get();
    VIPER_ASSIGN_OR_RETURN(auto* version,
                           r.AddGauge("viper_learner_policy_version", "Published LoRA version."));
    m.version = version->Get();
    VIPER_ASSIGN_OR_RETURN(
        auto* handed, r.AddCounter("viper_learner_episodes_total",
                                   "Episodes handed to the update loop, by outcome.", {"outcome"}));
    m.used = handed->WithLabels({"used"});
    m.stale = handed->WithLabels({"stale"});
    m.lost = handed->WithLabels({"lost_version"});
    VIPER_ASSIGN_OR_RETURN(
        auto* steps, r.AddCounter("viper_learner_env_steps_total", "Steps in used episodes."));
    m.env_steps = steps->Get();
    VIPER_ASSIGN_OR_RETURN(auto* bytes,
                           r.AddCounter("viper_learner_weights_published_bytes_total",
                                        "Bytes of LoRA + value-head tensors published."));
    m.bytes_published = bytes->Get();
    VIPER_ASSIGN_OR_RETURN(
        m.lag, r.AddHistogram("viper_learner_policy_lag", "Versions between acting and learning.",
                              {0, 1, 2, 3, 5, 8}));
    VIPER_ASSIGN_OR_RETURN(m.update_seconds,
                           r.AddHistogram("viper_learner_update_seconds", "Time of one PPO update.",
                                          ExponentialBuckets(0.1, 2, 12)));
    VIPER_ASSIGN_OR_RETURN(
        m.ppo, r.AddGauge("viper_learner_ppo", "Last update's PPO statistics.", {"stat"}));
    VIPER_ASSIGN_OR_RETURN(m.episodes_by_task,
                           r.AddCounter("viper_learner_task_episodes_total",
                                        "Used episodes by task type and result.", {"task", "won"}));
    return m;
  }
};

absl::Status RunOtherRank(const config::RunConfig& c, Collective* collective, PpoTrainer* trainer,
                          const LearnerProcessOptions& o) {
  while (true) {
    const std::string bytes = collective->BroadcastBytes("");
    if (bytes.empty()) return absl::OkStatus();
    uint64_t seed = 0;
    protocol::v1::SubmitRequest r;
    if (bytes.size() < sizeof(seed) || !r.ParseFromString(bytes.substr(sizeof(seed)))) {
      return absl::DataLossError("rank 0 sent an unreadable batch");
    }
    std::memcpy(&seed, bytes.data(), sizeof(seed));
    std::vector<protocol::Episode> episodes;
    for (auto& e : *r.mutable_episodes()) episodes.push_back(protocol::FromProto(std::move(e)));
    VIPER_ASSIGN_OR_RETURN(auto stats, trainer->Update(episodes, seed));
    if (o.progress)
      o.progress(absl::StrFormat("rank %d: update on %d samples", o.rank, stats.samples));
  }
}

}  // namespace

absl::Status RunLearner(const config::RunConfig& c, const LearnerProcessOptions& o) {
  auto say = [&](const std::string& s) {
    if (o.progress) o.progress(s);
  };
  torch::set_num_threads(c.threads);
  const fs::path run_dir = c.run_dir();
  const std::string ckpt_root = (run_dir / "checkpoints").string();
  std::error_code ec;
  fs::create_directories(run_dir, ec);
  if (ec)
    return absl::InternalError(
        absl::StrCat("cannot create ", run_dir.string(), ": ", ec.message()));

  agent::PolicyOptions po;
  po.normalisation = c.normalisation == "sum" ? models::ScoreNormalisation::kSum
                                              : models::ScoreNormalisation::kTokenMean;
  po.temperature = c.temperature;
  po.seed = c.seed;
  VIPER_ASSIGN_OR_RETURN(po.device, models::ParseAvailableDevice(c.device));
  VIPER_ASSIGN_OR_RETURN(po.dtype, models::ParseDtype(c.dtype));
  VIPER_ASSIGN_OR_RETURN(const CollectiveBackend backend,
                         ParseCollectiveBackend(c.learner_backend));
  VIPER_ASSIGN_OR_RETURN(auto policy, agent::Policy::Load(c.policy_base, c.policy_init, po));

  std::unique_ptr<Collective> collective;
  // One Gloo rank needs no collective; one NCCL rank still reduces through NCCL, so that a
  // single-GPU run exercises the backend a multi-GPU run uses.
  if (c.ranks > 1 || backend == CollectiveBackend::kNccl) {
    const int store_port = o.store_port > 0 ? o.store_port : c.learner_port + 1;
    VIPER_ASSIGN_OR_RETURN(
        collective, Collective::Connect(o.store_address.empty() ? c.learner_host : o.store_address,
                                        store_port, o.rank, c.ranks, /*timeout_s=*/120, backend));
    say(absl::StrFormat("learner rank %d: joined %d rank(s) (%s on %s)", o.rank, c.ranks,
                        CollectiveBackendName(backend), collective->device().str()));
  }
  std::function<void(torch::Tensor&)> all_reduce;
  if (collective) all_reduce = [&](torch::Tensor& t) { collective->AllReduceSum(t); };
  PpoTrainer trainer(policy.get(), c.ppo, o.rank, c.ranks, all_reduce);

  const nlohmann::json fingerprint = c.TrainingFingerprint();
  LearnerState state;
  if (auto latest = LatestCheckpoint(ckpt_root); latest.has_value()) {
    VIPER_ASSIGN_OR_RETURN(
        state, ReadCheckpoint(*latest, policy.get(), &trainer.optimizer(), fingerprint));
    say(absl::StrFormat("learner rank %d: resumed from %s (version %d, %d updates)", o.rank,
                        *latest, state.policy_version, state.updates));
  }
  if (o.rank != 0) return RunOtherRank(c, collective.get(), &trainer, o);

  // The ledger must agree with the checkpoint: drop lines written after it.
  const fs::path ledger_path = run_dir / kLedgerFile;
  const uint64_t ledger_bytes = state.counters.value("ledger_bytes", uint64_t{0});
  if (fs::exists(ledger_path))
    fs::resize_file(ledger_path, std::min<uint64_t>(ledger_bytes, fs::file_size(ledger_path)));
  std::ofstream ledger(ledger_path, std::ios::app);
  if (!ledger) return absl::InternalError(absl::StrCat("cannot open ", ledger_path.string()));

  MetricsRegistry registry;
  VIPER_ASSIGN_OR_RETURN(LearnerMetrics metrics, LearnerMetrics::Register(registry));
  learner::EpisodeIntakeOptions io;
  io.metrics = &registry;
  io.log = [&](absl::string_view line) { say(std::string(line)); };
  VIPER_ASSIGN_OR_RETURN(auto intake,
                         learner::EpisodeIntake::Open(run_dir.string(), state.wal_consumed_offset, io));
  learner::WeightPublisher publisher;
  VIPER_RETURN_IF_ERROR(publisher.Publish(agent::ExportWeights(*policy, state.policy_version)));
  learner::LearnerServerOptions so;
  so.address = absl::StrCat(c.bind_host, ":", c.learner_port);
  so.auth_token = c.auth_token;
  so.intake = intake.get();
  so.publisher = &publisher;
  VIPER_ASSIGN_OR_RETURN(auto server, learner::StartLearnerServer(so));
  std::unique_ptr<MetricsHttpServer> http;
  if (c.learner_metrics_port > 0) {
    VIPER_ASSIGN_OR_RETURN(
        http, MetricsHttpServer::Start(&registry,
                                       absl::StrCat(c.bind_host, ":", c.learner_metrics_port)));
  }
  say(absl::StrFormat("learner: serving on %s, version %d, %d pending episodes from the log",
                      so.address, state.policy_version, intake->pending()));

  auto counter = [&](const char* k) { return state.counters.value(k, int64_t{0}); };
  auto bump = [&](const char* k, int64_t d) { state.counters[k] = counter(k) + d; };
  std::string csv_note;
  VIPER_ASSIGN_OR_RETURN(std::ofstream csv,
                         OpenMetricsCsv((run_dir / "metrics.csv").string(),
                                        "unix_time,update,version,env_steps,episodes,success,"
                                        "policy_loss,value_loss,entropy,approx_kl,"
                                        "clip_fraction,grad_norm,update_seconds,steps_per_second,"
                                        "stale_total,lost_total,explained_variance",
                                        &csv_note));
  if (!csv_note.empty()) say(absl::StrCat("learner: ", csv_note));
  auto checkpoint = [&](uint64_t wal_offset) -> absl::Status {
    ledger.flush();
    state.wal_consumed_offset = wal_offset;
    state.counters["ledger_bytes"] = static_cast<uint64_t>(fs::file_size(ledger_path));
    VIPER_RETURN_IF_ERROR(WriteCheckpoint(ckpt_root, state, *policy, trainer.optimizer(),
                                          fingerprint, c.keep_checkpoints));
    say(absl::StrFormat("learner: checkpoint at update %d (version %d)", state.updates,
                        state.policy_version));
    return absl::OkStatus();
  };
  auto stopping = [&] { return o.stop != nullptr && o.stop->load(); };

  int64_t last_checkpoint = state.updates;
  auto collect_start = std::chrono::steady_clock::now();
  while (state.updates < c.updates && !stopping()) {
    const uint64_t batch_start_offset = intake->consumed_offset();
    std::vector<protocol::Episode> batch;
    std::vector<std::string> lines;
    int64_t steps = 0;
    while (steps < c.steps_per_update && !stopping()) {
      std::vector<protocol::Episode> got = intake->Take(64);
      if (got.empty()) {
        std::this_thread::sleep_for(std::chrono::milliseconds(20));
        continue;
      }
      for (protocol::Episode& e : got) {
        const int64_t lag = state.policy_version - e.policy_version;
        const char* outcome = lag < 0 ? "lost" : lag > c.max_policy_lag ? "stale" : "used";
        lines.push_back(absl::StrFormat("%s\t%d\t%d\t%d\t%d\t%s\n", e.id.actor_id, e.id.incarnation,
                                        e.id.seq, e.policy_version, state.updates, outcome));
        if (lag < 0) {
          metrics.lost->Increment();
          bump("episodes_lost_version", 1);
        } else if (lag > c.max_policy_lag) {
          metrics.stale->Increment();
          bump("episodes_stale", 1);
        } else {
          metrics.lag->Get()->Observe(static_cast<double>(lag));
          steps += static_cast<int64_t>(e.steps.size());
          batch.push_back(std::move(e));
        }
      }
    }
    if (steps < c.steps_per_update) {
      // Stopped mid-collection: leave these episodes to the next run (the checkpoint's log offset
      // is where this batch began, and its ledger lines are not written).
      VIPER_RETURN_IF_ERROR(checkpoint(batch_start_offset));
      last_checkpoint = state.updates;
      break;
    }
    const auto t0 = std::chrono::steady_clock::now();
    const uint64_t seed = MixSeed(c.seed, state.rng_counter++) & 0xffffffffu;
    if (collective) collective->BroadcastBytes(SerializeBatch(batch, seed));
    VIPER_ASSIGN_OR_RETURN(PpoStats stats, trainer.Update(batch, seed));
    const double update_s =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const double cycle_s =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - collect_start).count();
    collect_start = std::chrono::steady_clock::now();
    ++state.updates;
    ++state.policy_version;
    protocol::WeightSet weights = agent::ExportWeights(*policy, state.policy_version);
    int64_t bytes = 0;
    for (const auto& t : weights.tensors) bytes += static_cast<int64_t>(t.bytes.size());
    VIPER_RETURN_IF_ERROR(publisher.Publish(std::move(weights)));
    for (const auto& l : lines) ledger << l;
    ledger.flush();

    int wins = 0;
    for (const auto& e : batch) {
      wins += e.won;
      metrics.episodes_by_task->WithLabels({e.task_type, e.won ? "true" : "false"})->Increment();
    }
    bump("episodes_used", static_cast<int64_t>(batch.size()));
    bump("env_steps", steps);
    metrics.updates->Increment();
    metrics.version->Set(static_cast<double>(state.policy_version));
    metrics.used->Increment(static_cast<double>(batch.size()));
    metrics.env_steps->Increment(static_cast<double>(steps));
    metrics.bytes_published->Increment(static_cast<double>(bytes));
    metrics.update_seconds->Get()->Observe(update_s);
    for (const auto& [k, v] : std::vector<std::pair<std::string, double>>{
             {"policy_loss", stats.policy_loss},
             {"value_loss", stats.value_loss},
             {"entropy", stats.entropy},
             {"approx_kl", stats.approx_kl},
             {"clip_fraction", stats.clip_fraction},
             {"grad_norm", stats.grad_norm},
             {"explained_variance", stats.explained_variance},
             {"value_fit_loss", stats.value_fit_loss},
             {"reference_kl", stats.reference_kl}}) {
      metrics.ppo->WithLabels({k})->Set(v);
    }
    const double success = batch.empty() ? 0 : static_cast<double>(wins) / batch.size();
    csv << absl::StrFormat(
        "%.3f,%d,%d,%d,%d,%.4f,%.5f,%.5f,%.4f,%.5f,%.4f,%.4f,%.3f,%.2f,%d,%d,%.4f\n",
        std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count(),
        state.updates, state.policy_version, steps, batch.size(), success, stats.policy_loss,
        stats.value_loss, stats.entropy, stats.approx_kl, stats.clip_fraction, stats.grad_norm,
        update_s, steps / std::max(1e-9, cycle_s), counter("episodes_stale"),
        counter("episodes_lost_version"), stats.explained_variance);
    csv.flush();
    say(absl::StrFormat(
        "update %d/%d  v%d  %.1f steps/s  episodes %d  success %.2f  | pi %.4f  v %.4f  ent %.3f  "
        "kl %.4f  clip %.3f  ev %.2f  rkl %.4f  mb %d%s  | stale %d  %.1f s",
        state.updates, c.updates, state.policy_version, steps / std::max(1e-9, cycle_s),
        batch.size(), success, stats.policy_loss, stats.value_loss, stats.entropy, stats.approx_kl,
        stats.clip_fraction, stats.explained_variance, stats.reference_kl, stats.minibatches,
        stats.stopped_early ? " (kl stop)" : "", counter("episodes_stale"), update_s));
    if (state.updates % c.checkpoint_every == 0) {
      VIPER_RETURN_IF_ERROR(checkpoint(intake->consumed_offset()));
      last_checkpoint = state.updates;
    }
  }
  if (last_checkpoint != state.updates)
    VIPER_RETURN_IF_ERROR(checkpoint(intake->consumed_offset()));
  if (collective) collective->BroadcastBytes("");
  server->Shutdown();
  say(absl::StrFormat("learner: done at update %d (version %d)", state.updates,
                      state.policy_version));
  return absl::OkStatus();
}

absl::StatusOr<LedgerAudit> AuditRun(const std::string& run_dir) {
  LedgerAudit a;
  if (!fs::exists(fs::path(run_dir) / learner::kEpisodeWalFileName)) {
    return absl::NotFoundError(absl::StrCat(run_dir, " has no episode log (",
                                            learner::kEpisodeWalFileName, "): not a run folder"));
  }
  VIPER_ASSIGN_OR_RETURN(auto intake, learner::EpisodeIntake::Open(run_dir, 0));
  std::set<std::tuple<std::string, uint64_t, uint64_t>> acked;
  for (const auto& e : intake->TakeAll()) acked.insert({e.id.actor_id, e.id.incarnation, e.id.seq});
  a.acknowledged = static_cast<int64_t>(acked.size());
  std::set<std::tuple<std::string, uint64_t, uint64_t>> seen;
  const std::string ledger = (fs::path(run_dir) / kLedgerFile).string();
  std::string text;
  if (fs::exists(ledger)) {
    VIPER_ASSIGN_OR_RETURN(text, ReadTextFile(ledger));
  }
  for (absl::string_view line : absl::StrSplit(text, '\n', absl::SkipEmpty())) {
    std::vector<std::string> f = absl::StrSplit(line, '\t');
    if (f.size() != 6)
      return absl::DataLossError(absl::StrCat(ledger, ": malformed line \"", line, "\""));
    auto key = std::make_tuple(f[0], std::stoull(f[1]), std::stoull(f[2]));
    if (!seen.insert(key).second) ++a.handed_out_twice;
    if (!acked.count(key)) ++a.unknown;
    if (f[5] == "used")
      ++a.used;
    else if (f[5] == "stale")
      ++a.stale;
    else
      ++a.lost;
  }
  for (const auto& k : acked)
    if (!seen.count(k)) ++a.pending;
  return a;
}

}  // namespace viper::learner
