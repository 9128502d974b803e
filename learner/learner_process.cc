#include "learner/learner_process.h"

#include <algorithm>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <thread>
#include <utility>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/match.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "agent/policy.h"
#include "agent/weights.h"
#include "common/file_io.h"
#include "common/metrics/metrics.h"
#include "common/metrics/metrics_http_server.h"
#include "common/random.h"
#include "common/status_macros.h"
#include "env/catalog.h"
#include "learner/checkpoint.h"
#include "learner/collective.h"
#include "learner/metrics_csv.h"
#include "learner/ppo.h"
#include "learner/service/episode_intake.h"
#include "learner/service/learner_server.h"
#include "learner/service/lockstep_batch.h"
#include "learner/service/weight_publisher.h"
#include "models/core/device.h"
#include "protocol/episode_codec.h"

namespace viper::learner {

namespace fs = std::filesystem;

namespace {

constexpr char kLedgerFile[] = "episodes_used.tsv";
// The highest version ever published, written before actors can see it: a learner that resumes
// from an older checkpoint continues above it, so actors holding a lost version take the next.
constexpr char kPublishedVersionFile[] = "published_version";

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
    // Every series of the closed label set from the start, at 0: a success-rate panel divides
    // won="true" by all, and a series that appears only at the first win would leave it empty.
    for (env::TaskType t : env::kAllTaskTypes) {
      for (const char* won : {"true", "false"}) {
        m.episodes_by_task->WithLabels({std::string(env::TaskTypeName(t)), won});
      }
    }
    return m;
  }
};

// The inverse of SerializeBatch; false when `bytes` are not a batch.
bool DeserializeBatch(const std::string& bytes, std::vector<protocol::Episode>* episodes,
                      uint64_t* seed) {
  protocol::v1::SubmitRequest r;
  if (bytes.size() < sizeof(*seed) || !r.ParseFromString(bytes.substr(sizeof(*seed)))) {
    return false;
  }
  std::memcpy(seed, bytes.data(), sizeof(*seed));
  for (auto& e : *r.mutable_episodes()) episodes->push_back(protocol::FromProto(std::move(e)));
  return true;
}

using Clock = std::chrono::steady_clock;

double Seconds(Clock::duration d) { return std::chrono::duration<double>(d).count(); }

// What one collection gathered for the next update.
struct Batch {
  uint64_t start_offset = 0;                // the episode log offset the collection began at
  std::vector<protocol::Episode> episodes;  // fresh enough to learn from
  std::vector<std::string> ledger_lines;    // one per episode taken, whatever its outcome
  int64_t steps = 0;                        // in `episodes`
};

// One update as it is reported: the Prometheus metrics, the metrics.csv row and the progress
// line all read this, so they cannot disagree.
struct UpdateRecord {
  double unix_time = 0;  // when the update was published
  int64_t update = 0;
  int64_t version = 0;  // published by this update
  int64_t env_steps = 0;
  int64_t episodes = 0;         // learned from
  double success = 0;           // share of the episodes won
  double update_seconds = 0;    // the PPO update alone
  double steps_per_second = 0;  // over the whole cycle, collection included
  int64_t weight_bytes = 0;     // published
  int64_t stale_total = 0;      // run totals, resumes included
  int64_t lost_total = 0;
  PpoStats stats;
};

// The metrics.csv columns with one update's cells. The header is built from the same list, so
// a column cannot be added to one and not the other.
std::vector<std::pair<const char*, std::string>> CsvCells(const UpdateRecord& r) {
  const PpoStats& s = r.stats;
  return {{"unix_time", absl::StrFormat("%.3f", r.unix_time)},
          {"update", absl::StrFormat("%d", r.update)},
          {"version", absl::StrFormat("%d", r.version)},
          {"env_steps", absl::StrFormat("%d", r.env_steps)},
          {"episodes", absl::StrFormat("%d", r.episodes)},
          {"success", absl::StrFormat("%.4f", r.success)},
          {"policy_loss", absl::StrFormat("%.5f", s.policy_loss)},
          {"value_loss", absl::StrFormat("%.5f", s.value_loss)},
          {"entropy", absl::StrFormat("%.4f", s.entropy)},
          {"approx_kl", absl::StrFormat("%.5f", s.approx_kl)},
          {"clip_fraction", absl::StrFormat("%.4f", s.clip_fraction)},
          {"grad_norm", absl::StrFormat("%.4f", s.grad_norm)},
          {"update_seconds", absl::StrFormat("%.3f", r.update_seconds)},
          {"steps_per_second", absl::StrFormat("%.2f", r.steps_per_second)},
          {"stale_total", absl::StrFormat("%d", r.stale_total)},
          {"lost_total", absl::StrFormat("%d", r.lost_total)},
          {"explained_variance", absl::StrFormat("%.4f", s.explained_variance)}};
}

std::string CsvHeader() {
  return absl::StrJoin(CsvCells(UpdateRecord{}), ",",
                       [](std::string* out, const auto& cell) { out->append(cell.first); });
}

std::string CsvRow(const UpdateRecord& r) {
  return absl::StrJoin(CsvCells(r), ",",
                       [](std::string* out, const auto& cell) { out->append(cell.second); }) +
         "\n";
}

std::string ProgressLine(const UpdateRecord& r, int total_updates) {
  const PpoStats& s = r.stats;
  return absl::StrFormat(
      "update %d/%d  v%d  %.1f steps/s  episodes %d  success %.2f  | pi %.4f  v %.4f  ent %.3f  "
      "kl %.4f  clip %.3f  ev %.2f  rkl %.4f  mb %d%s  | stale %d  %.1f s",
      r.update, total_updates, r.version, r.steps_per_second, r.episodes, r.success, s.policy_loss,
      s.value_loss, s.entropy, s.approx_kl, s.clip_fraction, s.explained_variance, s.reference_kl,
      s.minibatches, s.stopped_early ? " (kl stop)" : "", r.stale_total, r.update_seconds);
}

void RecordMetrics(const UpdateRecord& r, const LearnerMetrics& m) {
  m.updates->Increment();
  m.version->Set(static_cast<double>(r.version));
  m.used->Increment(static_cast<double>(r.episodes));
  m.env_steps->Increment(static_cast<double>(r.env_steps));
  m.bytes_published->Increment(static_cast<double>(r.weight_bytes));
  m.update_seconds->Get()->Observe(r.update_seconds);
  const PpoStats& s = r.stats;
  for (const auto& [k, v] :
       std::vector<std::pair<std::string, double>>{{"policy_loss", s.policy_loss},
                                                   {"value_loss", s.value_loss},
                                                   {"entropy", s.entropy},
                                                   {"approx_kl", s.approx_kl},
                                                   {"clip_fraction", s.clip_fraction},
                                                   {"grad_norm", s.grad_norm},
                                                   {"explained_variance", s.explained_variance},
                                                   {"value_fit_loss", s.value_fit_loss},
                                                   {"reference_kl", s.reference_kl}}) {
    m.ppo->WithLabels({k})->Set(v);
  }
}

absl::StatusOr<agent::PolicyOptions> PolicyOptionsFor(const config::RunConfig& c) {
  agent::PolicyOptions po;
  po.normalisation = c.normalisation == "sum" ? models::ScoreNormalisation::kSum
                                              : models::ScoreNormalisation::kTokenMean;
  po.temperature = c.temperature;
  po.seed = c.seed;
  VIPER_ASSIGN_OR_RETURN(po.device, models::ParseAvailableDevice(c.device));
  VIPER_ASSIGN_OR_RETURN(po.dtype, models::ParseDtype(c.dtype));
  return po;
}

// One learner rank, from set-up to the last checkpoint. Members are declared in the order they
// are set up, so they are torn down in reverse: the servers before what they serve, the trainer
// before the collective and policy it uses.
class LearnerLoop {
 public:
  LearnerLoop(const config::RunConfig& c, const LearnerProcessOptions& o)
      : c_(c),
        o_(o),
        run_dir_(c.run_dir()),
        ckpt_root_((run_dir_ / "checkpoints").string()),
        ledger_path_(run_dir_ / kLedgerFile) {}

  absl::Status Run() {
    VIPER_RETURN_IF_ERROR(SetUpTrainer());
    VIPER_RETURN_IF_ERROR(Resume());
    if (o_.rank != 0) return FollowRankZero();
    VIPER_RETURN_IF_ERROR(OpenLedger());
    VIPER_RETURN_IF_ERROR(StartServing());
    VIPER_RETURN_IF_ERROR(OpenCsv());
    return Train();
  }

 private:
  // Set-up, in this order on every rank.
  absl::Status SetUpTrainer();
  absl::Status JoinRanks(CollectiveBackend backend);
  absl::Status Resume();
  // Ranks other than 0: run each update rank 0 broadcasts, until the empty message.
  absl::Status FollowRankZero();
  // The trainer's update, whose gradients are summed across ranks: UNAVAILABLE, naming the
  // lost rank, when the group breaks mid-update.
  absl::StatusOr<PpoStats> TrainStep(const std::vector<protocol::Episode>& episodes, uint64_t seed);
  // Set-up on rank 0 only.
  absl::Status OpenLedger();
  absl::Status StartServing();
  // Above the highest version a previous incarnation published, when its checkpoint is older.
  absl::Status SkipLostVersions();
  // Every version goes through here: recorded as published before the actors see it.
  absl::Status PublishVersion(protocol::WeightSet weights);
  bool IsLostVersion(int64_t version) const;
  absl::Status OpenCsv();

  // The update loop (rank 0) and its steps.
  absl::Status Train();
  bool CollectBatch(Batch* batch);
  bool CollectLockstepBatch(Batch* batch);
  void Admit(protocol::Episode&& e, Batch* batch);
  void AdmitLockstep(protocol::Episode&& e, LockstepBatch* lockstep, Batch* batch);
  std::string LedgerLine(const protocol::Episode& e, const char* outcome) const;
  absl::StatusOr<UpdateRecord> Update(const Batch& batch);
  absl::Status Publish(const Batch& batch, UpdateRecord* r);
  absl::Status Record(const Batch& batch, const UpdateRecord& r);
  // Runs `write` until it succeeds. A full disk is waited out (the intake refuses episodes
  // meanwhile, so actors keep theirs) and said once; any other error, or a stop, is returned.
  absl::Status UntilWritten(absl::string_view what, const std::function<absl::Status()>& write);
  absl::Status MaybeCheckpoint();
  absl::Status Checkpoint(uint64_t wal_offset);
  absl::Status Finish();

  void Say(const std::string& s) const {
    if (o_.progress) o_.progress(s);
  }
  bool Stopping() const { return o_.stop != nullptr && o_.stop->load(); }
  int64_t CounterValue(const char* k) const { return state_.counters.value(k, int64_t{0}); }
  void Bump(const char* k, int64_t d) { state_.counters[k] = CounterValue(k) + d; }

  const config::RunConfig& c_;
  const LearnerProcessOptions& o_;
  const fs::path run_dir_;
  const std::string ckpt_root_;
  const fs::path ledger_path_;

  std::unique_ptr<agent::Policy> policy_;
  std::unique_ptr<Collective> collective_;  // none for a single Gloo rank
  std::optional<PpoTrainer> trainer_;
  nlohmann::json fingerprint_;
  LearnerState state_;

  MetricsRegistry registry_;
  LearnerMetrics metrics_;
  std::unique_ptr<learner::EpisodeIntake> intake_;
  learner::WeightPublisher publisher_;
  std::unique_ptr<learner::LearnerServer> server_;
  std::unique_ptr<MetricsHttpServer> http_;
  std::string csv_path_;

  Clock::time_point collect_start_;  // of the current collect + update cycle
  int64_t last_checkpoint_ = 0;      // the update the newest checkpoint holds
};

absl::Status LearnerLoop::SetUpTrainer() {
  torch::set_num_threads(c_.threads);
  std::error_code ec;
  fs::create_directories(run_dir_, ec);
  if (ec) {
    return absl::InternalError(
        absl::StrCat("cannot create ", run_dir_.string(), ": ", ec.message()));
  }
  VIPER_ASSIGN_OR_RETURN(const agent::PolicyOptions po, PolicyOptionsFor(c_));
  VIPER_ASSIGN_OR_RETURN(const CollectiveBackend backend,
                         ParseCollectiveBackend(c_.learner_backend));
  VIPER_ASSIGN_OR_RETURN(policy_, agent::Policy::Load(c_.policy_base, c_.policy_init, po));
  VIPER_RETURN_IF_ERROR(JoinRanks(backend));
  std::function<void(torch::Tensor&)> all_reduce;
  if (collective_) {
    all_reduce = [collective = collective_.get()](torch::Tensor& t) {
      collective->AllReduceSum(t);
    };
  }
  trainer_.emplace(policy_.get(), c_.ppo, o_.rank, c_.ranks, all_reduce);
  return absl::OkStatus();
}

absl::Status LearnerLoop::JoinRanks(CollectiveBackend backend) {
  // One Gloo rank needs no collective; one NCCL rank still reduces through NCCL, so that a
  // single-GPU run exercises the backend a multi-GPU run uses.
  if (c_.ranks <= 1 && backend != CollectiveBackend::kNccl) return absl::OkStatus();
  const std::string& store_host = o_.store_address.empty() ? c_.learner_host : o_.store_address;
  const int store_port = o_.store_port > 0 ? o_.store_port : c_.learner_port + 1;
  VIPER_ASSIGN_OR_RETURN(collective_, Collective::Connect(store_host, store_port, o_.rank, c_.ranks,
                                                          /*timeout_s=*/120, backend));
  Say(absl::StrFormat("learner rank %d: joined %d rank(s) (%s on %s)", o_.rank, c_.ranks,
                      CollectiveBackendName(backend), collective_->device().str()));
  return absl::OkStatus();
}

absl::Status LearnerLoop::Resume() {
  fingerprint_ = c_.TrainingFingerprint();
  for (const std::string& name : RemoveAbandonedCheckpoints(ckpt_root_)) {
    Say(absl::StrCat("learner: removed the unfinished checkpoint ", name, " of a learner that no longer runs"));
  }
  if (auto latest = LatestCheckpoint(ckpt_root_); latest.has_value()) {
    VIPER_ASSIGN_OR_RETURN(
        state_, ReadCheckpoint(*latest, policy_.get(), &trainer_->optimizer(), fingerprint_));
    Say(absl::StrFormat("learner rank %d: resumed from %s (version %d, %d updates)", o_.rank,
                        *latest, state_.policy_version, state_.updates));
  }
  return absl::OkStatus();
}

absl::Status LearnerLoop::FollowRankZero() {
  while (true) {
    VIPER_ASSIGN_OR_RETURN(const std::string bytes, collective_->BroadcastBytes(""));
    if (bytes.empty()) return absl::OkStatus();
    uint64_t seed = 0;
    std::vector<protocol::Episode> episodes;
    if (!DeserializeBatch(bytes, &episodes, &seed)) {
      return absl::DataLossError("rank 0 sent an unreadable batch");
    }
    VIPER_ASSIGN_OR_RETURN(auto stats, TrainStep(episodes, seed));
    Say(absl::StrFormat("rank %d: update on %d samples", o_.rank, stats.samples));
  }
}

absl::StatusOr<PpoStats> LearnerLoop::TrainStep(const std::vector<protocol::Episode>& episodes, uint64_t seed) {
  try {
    return trainer_->Update(episodes, seed);
  } catch (const CollectiveLostError& e) {
    return absl::UnavailableError(e.what());
  }
}

absl::Status LearnerLoop::OpenLedger() {
  // The ledger must agree with the checkpoint: drop lines written after it.
  const uint64_t ledger_bytes = state_.counters.value("ledger_bytes", uint64_t{0});
  if (fs::exists(ledger_path_)) {
    fs::resize_file(ledger_path_, std::min<uint64_t>(ledger_bytes, fs::file_size(ledger_path_)));
  }
  return AppendWhole(ledger_path_.string(), "");  // creates it; says so when it cannot
}

absl::Status LearnerLoop::StartServing() {
  VIPER_ASSIGN_OR_RETURN(metrics_, LearnerMetrics::Register(registry_));
  learner::EpisodeIntakeOptions io;
  io.metrics = &registry_;
  io.min_free_bytes = static_cast<uint64_t>(c_.min_free_mb) << 20;
  io.log = [this](absl::string_view line) { Say(std::string(line)); };
  VIPER_ASSIGN_OR_RETURN(
      intake_, learner::EpisodeIntake::Open(run_dir_.string(), state_.wal_consumed_offset, io));
  VIPER_RETURN_IF_ERROR(SkipLostVersions());
  VIPER_RETURN_IF_ERROR(PublishVersion(agent::ExportWeights(*policy_, state_.policy_version)));
  learner::LearnerServerOptions so;
  so.address = absl::StrCat(c_.bind_host, ":", c_.learner_port);
  so.auth_token = c_.auth_token;
  so.tls = c_.tls;
  so.intake = intake_.get();
  so.publisher = &publisher_;
  VIPER_ASSIGN_OR_RETURN(server_, learner::StartLearnerServer(so));
  if (c_.learner_metrics_port > 0) {
    VIPER_ASSIGN_OR_RETURN(
        http_, MetricsHttpServer::Start(&registry_,
                                        absl::StrCat(c_.bind_host, ":", c_.learner_metrics_port)));
  }
  Say(absl::StrFormat("learner: serving on %s, version %d, %d pending episodes from the log",
                      so.address, state_.policy_version, intake_->pending()));
  return absl::OkStatus();
}

absl::Status LearnerLoop::SkipLostVersions() {
  const fs::path path = run_dir_ / kPublishedVersionFile;
  if (!fs::exists(path)) return absl::OkStatus();
  VIPER_ASSIGN_OR_RETURN(std::string text, ReadTextFile(path.string()));
  int64_t published = 0;
  if (!absl::SimpleAtoi(absl::StripAsciiWhitespace(text), &published) || published < 0) {
    return absl::DataLossError(absl::StrCat(path.string(), " does not hold a version number: \"",
                                            absl::StripAsciiWhitespace(text), "\""));
  }
  if (published <= state_.policy_version) return absl::OkStatus();
  // Versions checkpoint+1 .. published were seen by actors, but their updates are gone: their
  // episodes are lost, and the checkpoint's weights go out as a version above all of them.
  state_.counters["lost_versions"].push_back({state_.policy_version + 1, published});
  Say(absl::StrFormat(
      "learner: versions %d..%d were published but not checkpointed; their episodes are lost, and "
      "the weights of version %d continue as version %d",
      state_.policy_version + 1, published, state_.policy_version, published + 1));
  state_.policy_version = published + 1;
  state_.counters["oldest_usable_version"] = state_.policy_version;
  return absl::OkStatus();
}

bool LearnerLoop::IsLostVersion(int64_t version) const {
  auto it = state_.counters.find("lost_versions");
  if (it == state_.counters.end()) return false;
  for (const auto& range : *it) {
    if (version >= range[0].get<int64_t>() && version <= range[1].get<int64_t>()) return true;
  }
  return false;
}

absl::Status LearnerLoop::PublishVersion(protocol::WeightSet weights) {
  weights.oldest_usable_version =
      std::max(weights.version - c_.max_policy_lag, CounterValue("oldest_usable_version"));
  const std::string published = absl::StrCat(weights.version, "\n");
  VIPER_RETURN_IF_ERROR(UntilWritten("the published version", [&] {
    return WriteFileAtomically((run_dir_ / kPublishedVersionFile).string(), published);
  }));
  return publisher_.Publish(std::move(weights));
}

absl::Status LearnerLoop::OpenCsv() {
  std::string note;
  csv_path_ = (run_dir_ / "metrics.csv").string();
  // Checks (or writes) the header; rows are then appended whole (UntilWritten + AppendWhole).
  VIPER_ASSIGN_OR_RETURN(std::ofstream header, OpenMetricsCsv(csv_path_, CsvHeader(), &note));
  if (!note.empty()) Say(absl::StrCat("learner: ", note));
  return absl::OkStatus();
}

absl::Status LearnerLoop::Train() {
  last_checkpoint_ = state_.updates;
  collect_start_ = Clock::now();
  while (state_.updates < c_.updates && !Stopping()) {
    Batch batch;
    if (!CollectBatch(&batch)) {
      // Stopped mid-collection: leave these episodes to the next run (the checkpoint's log offset
      // is where this batch began, and its ledger lines are not written).
      VIPER_RETURN_IF_ERROR(Checkpoint(batch.start_offset));
      break;
    }
    VIPER_ASSIGN_OR_RETURN(UpdateRecord record, Update(batch));
    VIPER_RETURN_IF_ERROR(Publish(batch, &record));
    VIPER_RETURN_IF_ERROR(Record(batch, record));
    VIPER_RETURN_IF_ERROR(MaybeCheckpoint());
  }
  return Finish();
}

// Takes episodes until the batch holds steps_per_update usable steps; false when stopped first.
bool LearnerLoop::CollectBatch(Batch* batch) {
  if (c_.lockstep) return CollectLockstepBatch(batch);
  batch->start_offset = intake_->consumed_offset();
  while (batch->steps < c_.steps_per_update && !Stopping()) {
    std::vector<protocol::Episode> got = intake_->Take(64);
    if (got.empty()) {
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
      continue;
    }
    for (protocol::Episode& e : got) Admit(std::move(e), batch);
  }
  return batch->steps >= c_.steps_per_update;
}

// Takes episodes until every actor's share of this version is in, then puts them in the order
// the update learns in; false when stopped first. Says which actors it waits for once a minute.
bool LearnerLoop::CollectLockstepBatch(Batch* batch) {
  batch->start_offset = intake_->consumed_offset();
  LockstepBatch lockstep(c_.actors, c_.LockstepShare());
  auto next_report = Clock::now() + std::chrono::seconds(60);
  while (!lockstep.complete() && !Stopping()) {
    // One at a time: episodes after the last one this batch needs stay for the next batch.
    std::vector<protocol::Episode> got = intake_->Take(1);
    if (got.empty()) {
      if (Clock::now() > next_report) {
        Say(absl::StrCat("learner: update ", state_.updates + 1, " (lockstep) waits for ",
                         lockstep.Missing()));
        next_report = Clock::now() + std::chrono::seconds(60);
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
      continue;
    }
    AdmitLockstep(std::move(got[0]), &lockstep, batch);
  }
  LockstepBatch::Order(&batch->episodes);
  return lockstep.complete();
}

std::string LearnerLoop::LedgerLine(const protocol::Episode& e, const char* outcome) const {
  return absl::StrFormat("%s\t%d\t%d\t%d\t%d\t%s\n", e.id.actor_id, e.id.incarnation, e.id.seq,
                         e.policy_version, state_.updates, outcome);
}

// The policy-lag policy: an episode acted by a version newer than ours, or by one a crashed learner
// published but never checkpointed (SkipLostVersions), is lost; one further behind than max_policy_lag is stale; only
// the rest are learned from. Every episode gets a ledger line, written once the update is out.
void LearnerLoop::Admit(protocol::Episode&& e, Batch* batch) {
  const int64_t lag =
      IsLostVersion(e.policy_version) ? -1 : state_.policy_version - e.policy_version;
  const char* outcome = lag < 0 ? "lost" : lag > c_.max_policy_lag ? "stale" : "used";
  batch->ledger_lines.push_back(LedgerLine(e, outcome));
  if (lag < 0) {
    metrics_.lost->Increment();
    Bump("episodes_lost_version", 1);
  } else if (lag > c_.max_policy_lag) {
    metrics_.stale->Increment();
    Bump("episodes_stale", 1);
  } else {
    metrics_.lag->Get()->Observe(static_cast<double>(lag));
    batch->steps += static_cast<int64_t>(e.steps.size());
    batch->episodes.push_back(std::move(e));
  }
}

// Lockstep: an episode of another version, beyond its actor's share (an actor restarted mid-share
// plays it again) or from an actor outside the run's count is not learned from (ledger: stale).
void LearnerLoop::AdmitLockstep(protocol::Episode&& e, LockstepBatch* lockstep, Batch* batch) {
  if (e.policy_version != state_.policy_version) {
    Admit(std::move(e), batch);  // lost or stale by the lag policy (max_policy_lag is 0)
    return;
  }
  if (lockstep->Offer(e.id) != LockstepBatch::Verdict::kUse) {
    batch->ledger_lines.push_back(LedgerLine(e, "stale"));
    metrics_.stale->Increment();
    Bump("episodes_stale", 1);
    return;
  }
  Admit(std::move(e), batch);
}

// Runs the PPO update on every rank and counts it; the record gets all but what Publish adds.
absl::StatusOr<UpdateRecord> LearnerLoop::Update(const Batch& batch) {
  const auto t0 = Clock::now();
  const uint64_t seed = MixSeed(c_.seed, state_.rng_counter++) & 0xffffffffu;
  if (collective_) VIPER_RETURN_IF_ERROR(collective_->BroadcastBytes(SerializeBatch(batch.episodes, seed)).status());
  UpdateRecord r;
  VIPER_ASSIGN_OR_RETURN(r.stats, TrainStep(batch.episodes, seed));
  r.update_seconds = Seconds(Clock::now() - t0);
  const double cycle_s = Seconds(Clock::now() - collect_start_);
  collect_start_ = Clock::now();
  r.update = ++state_.updates;
  r.version = ++state_.policy_version;
  int wins = 0;
  for (const auto& e : batch.episodes) wins += e.won;
  r.episodes = static_cast<int64_t>(batch.episodes.size());
  r.env_steps = batch.steps;
  r.success = batch.episodes.empty() ? 0 : static_cast<double>(wins) / batch.episodes.size();
  r.steps_per_second = batch.steps / std::max(1e-9, cycle_s);
  r.stale_total = CounterValue("episodes_stale");
  r.lost_total = CounterValue("episodes_lost_version");
  return r;
}

// Makes the new version current for the actors, then writes the batch's ledger lines.
absl::Status LearnerLoop::Publish(const Batch& batch, UpdateRecord* r) {
  protocol::WeightSet weights = agent::ExportWeights(*policy_, state_.policy_version);
  for (const auto& t : weights.tensors) r->weight_bytes += static_cast<int64_t>(t.bytes.size());
  VIPER_RETURN_IF_ERROR(PublishVersion(std::move(weights)));
  const std::string lines = absl::StrJoin(batch.ledger_lines, "");
  VIPER_RETURN_IF_ERROR(UntilWritten("the episode ledger", [&] { return AppendWhole(ledger_path_.string(), lines); }));
  r->unix_time =
      std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
  return absl::OkStatus();
}

absl::Status LearnerLoop::UntilWritten(absl::string_view what, const std::function<absl::Status()>& write) {
  bool waiting = false;
  std::string last_message;
  while (true) {
    absl::Status s = write();
    if (s.ok()) {
      if (waiting) Say(absl::StrCat("learner: space again; ", what, " written"));
      return s;
    }
    std::error_code ec;
    const bool full = absl::IsResourceExhausted(s) || absl::StrContains(s.message(), "No space left") ||
                      fs::space(run_dir_, ec).available < (64 << 10);
    if (!full || Stopping()) return s;
    if (!waiting) {
      Say(absl::StrCat("learner: the disk of ", run_dir_.string(), " is full (", s.message(), "); ", what,
                       " waits for space, retried every 2 s; episodes are refused until then"));
      waiting = true;
    } else if (s.message() != last_message) {
      Say(absl::StrCat("learner: still waiting to write ", what, ": ", s.message()));
    }
    last_message = std::string(s.message());
    absl::SleepFor(absl::Seconds(2));
  }
}

absl::Status LearnerLoop::Record(const Batch& batch, const UpdateRecord& r) {
  for (const auto& e : batch.episodes) {
    metrics_.episodes_by_task->WithLabels({e.task_type, e.won ? "true" : "false"})->Increment();
  }
  Bump("episodes_used", r.episodes);
  Bump("env_steps", r.env_steps);
  RecordMetrics(r, metrics_);
  VIPER_RETURN_IF_ERROR(UntilWritten("metrics.csv", [&] { return AppendWhole(csv_path_, CsvRow(r)); }));
  Say(ProgressLine(r, c_.updates));
  return absl::OkStatus();
}

absl::Status LearnerLoop::MaybeCheckpoint() {
  if (state_.updates % c_.checkpoint_every != 0) return absl::OkStatus();
  return Checkpoint(intake_->consumed_offset());
}

// `wal_offset`: where the episode log is read from again on resume.
absl::Status LearnerLoop::Checkpoint(uint64_t wal_offset) {
  state_.wal_consumed_offset = wal_offset;
  state_.counters["ledger_bytes"] = static_cast<uint64_t>(fs::file_size(ledger_path_));
  VIPER_RETURN_IF_ERROR(UntilWritten("the checkpoint", [&] {
    return WriteCheckpoint(ckpt_root_, state_, *policy_, trainer_->optimizer(), fingerprint_, c_.keep_checkpoints);
  }));
  last_checkpoint_ = state_.updates;
  Say(absl::StrFormat("learner: checkpoint at update %d (version %d)", state_.updates,
                      state_.policy_version));
  return absl::OkStatus();
}

absl::Status LearnerLoop::Finish() {
  if (last_checkpoint_ != state_.updates) {
    VIPER_RETURN_IF_ERROR(Checkpoint(intake_->consumed_offset()));
  }
  if (collective_) VIPER_RETURN_IF_ERROR(collective_->BroadcastBytes("").status());  // the other ranks' end
  server_->Shutdown();
  Say(absl::StrFormat("learner: done at update %d (version %d)", state_.updates,
                      state_.policy_version));
  return absl::OkStatus();
}

}  // namespace

absl::Status RunLearner(const config::RunConfig& c, const LearnerProcessOptions& o) {
  return LearnerLoop(c, o).Run();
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
