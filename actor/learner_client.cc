#include "actor/learner_client.h"

#include <malloc.h>

#include <algorithm>
#include <cstdio>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "common/grpc/client_channel.h"
#include "common/grpc/grpc_auth.h"
#include "grpcpp/create_channel.h"
#include "grpcpp/security/credentials.h"
#include "grpcpp/support/channel_arguments.h"
#include "protocol/episode_codec.h"
#include "protocol/weight_chunks.h"

namespace viper::actor {
namespace {

namespace v1 = ::viper::learner::v1;

uint64_t SeedFrom(uint64_t seed) {
  if (seed != 0) return seed;
  std::random_device device;
  return (uint64_t{device()} << 32) ^ device();
}

absl::Duration Jittered(absl::Duration backoff, std::mt19937_64& rng) {
  std::uniform_real_distribution<double> fraction(0.5, 1.0);
  return backoff * fraction(rng);
}

// The wait between failed calls of the outbox and the watcher: a jittered `backoff` during which
// the channel is polled (a reconnect only progresses while someone polls); false once `*stopping`.
bool PollingBackoff(grpc::ChannelInterface* channel, absl::Mutex* mu, const bool* stopping,
                    std::mt19937_64* rng, absl::Duration backoff) {
  absl::Time until;
  {
    absl::MutexLock lock(mu);
    until = absl::Now() + Jittered(backoff, *rng);
  }
  const auto stopped = [&] {
    absl::MutexLock lock(mu);
    return *stopping;
  };
  WaitPollingChannel(channel, until, stopped);
  return !stopped();
}


void LogTo(const std::function<void(absl::string_view)>& log, absl::string_view prefix,
           absl::string_view line) {
  if (log) {
    log(line);
  } else {
    std::fprintf(stderr, "%.*s: %.*s\n", static_cast<int>(prefix.size()), prefix.data(),
                 static_cast<int>(line.size()), line.data());
  }
}

}  // namespace

void KeepFreedReceiveBuffers() {
  mallopt(M_MMAP_THRESHOLD, 32 << 20);
  mallopt(M_TRIM_THRESHOLD, 128 << 20);
}

std::shared_ptr<grpc::Channel> CreateLearnerChannel(const std::string& target,
                                                    const ChannelSecurity& security,
                                                    int max_receive_message_bytes) {
  grpc::ChannelArguments args;
  security.ApplyTo(&args);
  args.SetMaxReceiveMessageSize(max_receive_message_bytes);
  // A weight stream is idle between versions (minutes); without pings a learner host that
  // vanished without closing the TCP connection would never be noticed.
  ApplyClientChannelPolicy(ClientChannelPolicy{}, &args);
  // A version is ~100 MiB in 1 MiB messages: a receive window and HTTP/2 frames sized for that
  // (gRPC's defaults: 64 KiB window growing by probing, 16 KiB frames) let the learner put a
  // whole message on the wire at once.
  args.SetInt(GRPC_ARG_HTTP2_STREAM_LOOKAHEAD_BYTES, 8 << 20);
  args.SetInt(GRPC_ARG_HTTP2_MAX_FRAME_SIZE, 4 << 20);
  return grpc::CreateCustomChannel(target, security.credentials(), args);
}

absl::Status RetryOptions::Validate() const {
  if (initial_backoff <= absl::ZeroDuration() || max_backoff < initial_backoff) {
    return absl::InvalidArgumentError("RetryOptions needs 0 < initial_backoff <= max_backoff");
  }
  if (!(backoff_multiplier >= 1.0)) {
    return absl::InvalidArgumentError("RetryOptions.backoff_multiplier must be >= 1");
  }
  return absl::OkStatus();
}

absl::Status EpisodeOutboxOptions::Validate() const {
  if (max_episodes < 1 || max_batch_episodes < 1 || max_batch_bytes < 1024) {
    return absl::InvalidArgumentError(
        "EpisodeOutboxOptions needs max_episodes >= 1, max_batch_episodes >= 1, "
        "max_batch_bytes >= 1024");
  }
  if (call_deadline <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError("EpisodeOutboxOptions.call_deadline must be positive");
  }
  return retry.Validate();
}

absl::Status WeightWatcherOptions::Validate() const {
  if (!actor_id.empty()) {
    if (absl::Status s = protocol::ValidateActorId(actor_id, "actor_id"); !s.ok()) return s;
  }
  return retry.Validate();
}

// ----------------------------------------------------------------------------------------------
// EpisodeOutbox

EpisodeOutbox::EpisodeOutbox(std::shared_ptr<grpc::ChannelInterface> channel,
                             EpisodeOutboxOptions options)
    : channel_(channel),
      stub_(v1::LearnerService::NewStub(std::move(channel))),
      options_(std::move(options)),
      options_status_(options_.Validate()) {
  {
    absl::MutexLock lock(&mu_);
    rng_.seed(SeedFrom(options_.retry.jitter_seed));
  }
  if (!options_status_.ok()) return;  // Push reports it; no thread to run
  absl::MutexLock lock(&join_mu_);
  sender_ = std::thread([this] { SenderLoop(); });
}

EpisodeOutbox::~EpisodeOutbox() { Stop(); }

void EpisodeOutbox::Log(absl::string_view line) const {
  LogTo(options_.log, "episode_outbox", line);
}

absl::Status EpisodeOutbox::Push(protocol::Episode episode, absl::Duration wait) {
  if (!options_status_.ok()) return options_status_;
  // The learner would reject it anyway; saying so here names the bug in the actor at once.
  if (options_.validate_on_push) {
    if (absl::Status s = protocol::ValidateEpisode(episode); !s.ok()) return s;
  }
  const absl::Time deadline = absl::Now() + wait;
  absl::MutexLock lock(&mu_);
  while (!stopping_ && queue_.size() >= options_.max_episodes) {
    if (cv_.WaitWithDeadline(&mu_, deadline) && queue_.size() >= options_.max_episodes &&
        absl::Now() >= deadline) {
      break;
    }
  }
  if (stopping_) return absl::FailedPreconditionError("EpisodeOutbox is stopped");
  if (queue_.size() >= options_.max_episodes) {
    return absl::ResourceExhaustedError(
        absl::StrCat("episode outbox is full (", options_.max_episodes,
                     " unacknowledged episodes; is the learner reachable?)"));
  }
  queue_.push_back(std::move(episode));
  ++counters_.pushed;
  cv_.SignalAll();
  return absl::OkStatus();
}

absl::Status EpisodeOutbox::Flush(absl::Duration timeout) {
  const absl::Time deadline = absl::Now() + timeout;
  absl::MutexLock lock(&mu_);
  while (!queue_.empty()) {
    if (cv_.WaitWithDeadline(&mu_, deadline) && absl::Now() >= deadline) break;
  }
  if (queue_.empty()) return absl::OkStatus();
  return absl::DeadlineExceededError(absl::StrCat(
      queue_.size(), " episodes still unacknowledged after ", absl::FormatDuration(timeout)));
}

void EpisodeOutbox::Stop() {
  {
    absl::MutexLock lock(&mu_);
    stopping_ = true;
    if (in_flight_ != nullptr) in_flight_->TryCancel();
    cv_.SignalAll();
  }
  absl::MutexLock lock(&join_mu_);
  if (sender_.joinable()) sender_.join();
}

size_t EpisodeOutbox::queued() const {
  absl::MutexLock lock(&mu_);
  return queue_.size();
}

OutboxCounters EpisodeOutbox::counters() const {
  absl::MutexLock lock(&mu_);
  return counters_;
}

bool EpisodeOutbox::Backoff(absl::Duration backoff) {
  return PollingBackoff(channel_.get(), &mu_, &stopping_, &rng_, backoff);
}

void EpisodeOutbox::SenderLoop() {
  SenderState state{options_.retry.initial_backoff, options_.max_batch_episodes,
                    /*failures_in_row=*/0};
  while (true) {
    std::vector<const protocol::Episode*> batch;
    if (!WaitForBatch(state.batch_limit, &batch)) return;
    v1::SubmitRequest request;
    if (!BuildRequest(batch, &request)) {
      absl::MutexLock lock(&mu_);
      DropFront(absl::StrCat("larger than max_batch_bytes (", options_.max_batch_bytes, ")"));
      continue;
    }
    const size_t n = static_cast<size_t>(request.episodes_size());
    grpc::ClientContext context;
    if (!PrepareCall(&context, n)) return;
    v1::SubmitResponse response;
    const grpc::Status status = stub_->SubmitEpisodes(&context, request, &response);
    // Outside mu_: a probe takes up to seconds. Only for the failures that are logged.
    state.tls_reason.clear();
    if (status.error_code() == grpc::StatusCode::UNAVAILABLE && options_.tls_diagnoser != nullptr &&
        (state.failures_in_row == 0 || (state.failures_in_row + 1) % 20 == 0)) {
      state.tls_reason = options_.tls_diagnoser->Explain();
    }
    absl::Duration wait;
    {
      absl::MutexLock lock(&mu_);
      in_flight_ = nullptr;
      if (stopping_) return;
      std::optional<absl::Duration> backoff = HandleCallResult(status, response, n, &state);
      if (!backoff.has_value()) continue;  // send the next batch at once
      wait = *backoff;
    }
    if (!Backoff(wait)) return;  // Backoff takes mu_ itself
  }
}

bool EpisodeOutbox::WaitForBatch(size_t limit, std::vector<const protocol::Episode*>* batch) {
  // The batch is a prefix of the queue. Only this thread removes entries, and deque::push_back
  // keeps references valid, so the episodes can be serialized without holding mu_.
  absl::MutexLock lock(&mu_);
  while (!stopping_ && queue_.empty()) cv_.Wait(&mu_);
  if (stopping_) return false;
  const size_t n = std::min(limit, queue_.size());
  for (size_t i = 0; i < n; ++i) batch->push_back(&queue_[i]);
  return true;
}

bool EpisodeOutbox::BuildRequest(const std::vector<const protocol::Episode*>& batch,
                                 v1::SubmitRequest* request) const {
  request->set_protocol_version(protocol::kLearnerProtocolVersion);
  size_t bytes = 0;
  for (const protocol::Episode* e : batch) {
    v1::Episode* p = request->add_episodes();
    protocol::ToProto(*e, p);
    const size_t size = p->ByteSizeLong();
    if (bytes + size > options_.max_batch_bytes) {
      // The rest waits for the next call; only an episode too big on its own is a problem.
      request->mutable_episodes()->RemoveLast();
      return request->episodes_size() != 0;
    }
    bytes += size;
  }
  return true;
}

bool EpisodeOutbox::PrepareCall(grpc::ClientContext* context, size_t n) {
  context->set_deadline(absl::ToChronoTime(absl::Now() + options_.call_deadline));
  AttachBearerToken(context, options_.auth_token);
  absl::MutexLock lock(&mu_);
  if (stopping_) return false;
  in_flight_ = context;
  counters_.sent += n;
  ++counters_.calls;
  return true;
}

std::optional<absl::Duration> EpisodeOutbox::HandleCallResult(const grpc::Status& status,
                                                              const v1::SubmitResponse& response,
                                                              size_t n, SenderState* state) {
  if (status.ok()) {
    // Acks must answer our episodes in order; anything else is a broken server, and resending
    // is safe (dedup), so treat it like a failed call.
    if (AcksMatchBatch(response, n)) {
      ApplyAcks(response, n);
      state->backoff = options_.retry.initial_backoff;
      state->batch_limit = std::min(options_.max_batch_episodes, state->batch_limit * 2);
      if (state->failures_in_row > 0) {
        Log(absl::StrCat("learner reachable again after ", state->failures_in_row,
                         " failed calls"));
      }
      state->failures_in_row = 0;
      return std::nullopt;
    }
    Log(absl::StrCat("SubmitEpisodes answered ", response.acks_size(), " acks for ", n,
                     " episodes (or acks out of order); resending"));
  } else if (status.error_code() == grpc::StatusCode::INVALID_ARGUMENT) {
    HandleRefusedRequest(status, n, state);
    return std::nullopt;
  }
  return CountFailedCall(status, n, state);
}

bool EpisodeOutbox::AcksMatchBatch(const v1::SubmitResponse& response, size_t n) const {
  bool matches = response.acks_size() == static_cast<int>(n);
  for (size_t i = 0; matches && i < n; ++i) {
    const v1::Ack& a = response.acks(static_cast<int>(i));
    matches =
        protocol::FromProto(a.id()) == queue_[i].id && a.status() != v1::Ack::STATUS_UNSPECIFIED;
  }
  return matches;
}

void EpisodeOutbox::ApplyAcks(const v1::SubmitResponse& response, size_t n) {
  for (size_t i = 0; i < n; ++i) {
    const v1::Ack& a = response.acks(static_cast<int>(i));
    if (a.status() == v1::Ack::REJECTED) {
      ++counters_.rejected;
      Log(absl::StrCat("learner rejected episode ", protocol::EpisodeIdString(queue_.front().id),
                       ": ", a.reason()));
    } else {
      ++counters_.acked;
      if (a.status() == v1::Ack::DUPLICATE) ++counters_.duplicates;
    }
    queue_.pop_front();
  }
  cv_.SignalAll();
}

void EpisodeOutbox::HandleRefusedRequest(const grpc::Status& status, size_t n, SenderState* state) {
  // The request as a whole was refused (e.g. more episodes than the learner takes per call).
  // Halve the batch; a single episode refused like this is dropped.
  if (n > 1) {
    state->batch_limit = std::max<size_t>(1, n / 2);
    ++counters_.retries;
    return;
  }
  DropFront(absl::StrCat("learner refused the request: ", status.error_message()));
}

absl::Duration EpisodeOutbox::CountFailedCall(const grpc::Status& status, size_t n,
                                              SenderState* state) {
  ++counters_.retries;
  ++state->failures_in_row;
  // Halving also helps when the request was too large for the server (RESOURCE_EXHAUSTED).
  if (status.error_code() == grpc::StatusCode::RESOURCE_EXHAUSTED && n > 1) {
    state->batch_limit = std::max<size_t>(1, n / 2);
  }
  // Log the first failure of a streak and then every 20th, so a learner restart is one line.
  if (state->failures_in_row == 1 || state->failures_in_row % 20 == 0) {
    Log(absl::StrCat("SubmitEpisodes failed (", state->failures_in_row, " in a row, ",
                     queue_.size(), " episodes queued): code ",
                     static_cast<int>(status.error_code()), " ", status.error_message(),
                     state->tls_reason.empty() ? "" : absl::StrCat("; ", state->tls_reason)));
  }
  const absl::Duration wait = state->backoff;
  state->backoff =
      std::min(state->backoff * options_.retry.backoff_multiplier, options_.retry.max_backoff);
  return wait;
}

void EpisodeOutbox::DropFront(absl::string_view why) {
  Log(absl::StrCat("dropping episode ", protocol::EpisodeIdString(queue_.front().id), ": ", why));
  queue_.pop_front();
  ++counters_.rejected;
  cv_.SignalAll();
}

// ----------------------------------------------------------------------------------------------
// WeightWatcher

WeightWatcher::WeightWatcher(std::shared_ptr<grpc::ChannelInterface> channel,
                             WeightWatcherOptions options)
    : channel_(channel), stub_(v1::LearnerService::NewStub(std::move(channel))), options_(std::move(options)) {
  {
    absl::MutexLock lock(&mu_);
    rng_.seed(SeedFrom(options_.retry.jitter_seed));
    version_ = options_.have_version;
  }
  if (absl::Status s = options_.Validate(); !s.ok()) {
    Log(absl::StrCat("not watching: ", s.message()));
    return;
  }
  absl::MutexLock lock(&join_mu_);
  thread_ = std::thread([this] { StreamLoop(); });
}

WeightWatcher::~WeightWatcher() { Stop(); }

void WeightWatcher::Log(absl::string_view line) const {
  LogTo(options_.log, "weight_watcher", line);
}

std::shared_ptr<const protocol::WeightSet> WeightWatcher::Latest() const {
  return std::atomic_load(&latest_);
}

int64_t WeightWatcher::latest_version() const {
  absl::MutexLock lock(&mu_);
  return version_;
}

absl::StatusOr<std::shared_ptr<const protocol::WeightSet>> WeightWatcher::WaitForVersion(
    int64_t version, absl::Duration timeout) {
  const absl::Time deadline = absl::Now() + timeout;
  absl::MutexLock lock(&mu_);
  while (!stopping_ && (version_ < version || std::atomic_load(&latest_) == nullptr)) {
    if (cv_.WaitWithDeadline(&mu_, deadline) && absl::Now() >= deadline) break;
  }
  if (version_ >= version && std::atomic_load(&latest_) != nullptr) {
    return std::atomic_load(&latest_);
  }
  if (stopping_) return absl::CancelledError("WeightWatcher stopped");
  return absl::DeadlineExceededError(
      absl::StrCat("weight version ", version, " not received within ",
                   absl::FormatDuration(timeout), " (have ", version_, ")"));
}

void WeightWatcher::Stop() {
  {
    absl::MutexLock lock(&mu_);
    stopping_ = true;
    if (in_flight_ != nullptr) in_flight_->TryCancel();
    cv_.SignalAll();
  }
  absl::MutexLock lock(&join_mu_);
  if (thread_.joinable()) thread_.join();
}

WatcherCounters WeightWatcher::counters() const {
  absl::MutexLock lock(&mu_);
  return counters_;
}

bool WeightWatcher::Backoff(absl::Duration backoff) {
  return PollingBackoff(channel_.get(), &mu_, &stopping_, &rng_, backoff);
}

void WeightWatcher::StreamLoop() {
  absl::Duration backoff = options_.retry.initial_backoff;
  while (true) {
    grpc::ClientContext context;
    AttachBearerToken(&context, options_.auth_token);
    v1::WatchRequest request;
    request.set_protocol_version(protocol::kLearnerProtocolVersion);
    request.set_actor_id(options_.actor_id);
    {
      absl::MutexLock lock(&mu_);
      if (stopping_) return;
      in_flight_ = &context;
      ++counters_.streams;
      // Only what is newer than what we hold: a reconnect does not download the same version.
      request.set_have_version(version_);
    }
    std::unique_ptr<grpc::ClientReader<v1::WeightsChunk>> reader =
        stub_->WatchWeights(&context, request);
    protocol::WeightSetAssembler assembler;
    bool received = false;
    std::string problem;
    v1::WeightsChunk chunk;
    while (reader->Read(&chunk)) {
      absl::StatusOr<std::optional<protocol::WeightSet>> done = assembler.Add(std::move(chunk));
      chunk.Clear();
      if (!done.ok()) {
        problem = std::string(done.status().message());
        {
          absl::MutexLock lock(&mu_);
          ++counters_.bad_chunks;
        }
        // Start over on a fresh stream; the server resends the current version from its start.
        context.TryCancel();
        while (reader->Read(&chunk)) {
        }
        break;
      }
      if (!done->has_value()) continue;
      auto set = std::make_shared<const protocol::WeightSet>(std::move(**done));
      absl::MutexLock lock(&mu_);
      if (set->version > version_) {
        version_ = set->version;
        std::atomic_store(&latest_, std::shared_ptr<const protocol::WeightSet>(std::move(set)));
        ++counters_.versions;
        received = true;
        cv_.SignalAll();
      }
    }
    const grpc::Status status = reader->Finish();
    {
      absl::MutexLock lock(&mu_);
      in_flight_ = nullptr;
      if (stopping_) return;
      ++counters_.stream_errors;
    }
    if (status.error_code() == grpc::StatusCode::UNAVAILABLE && options_.tls_diagnoser != nullptr) {
      if (std::string reason = options_.tls_diagnoser->Explain(); !reason.empty()) {
        problem = absl::StrCat(reason, " [gRPC: ", status.error_message(), "]");
      }
    }
    Log(absl::StrCat("weights stream ended (",
                     problem.empty() ? absl::StrCat("code ", static_cast<int>(status.error_code()),
                                                    " ", status.error_message())
                                     : problem,
                     "); reconnecting"));
    if (received) backoff = options_.retry.initial_backoff;
    if (!Backoff(backoff)) return;
    backoff = std::min(backoff * options_.retry.backoff_multiplier, options_.retry.max_backoff);
  }
}

}  // namespace viper::actor
