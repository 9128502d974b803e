// Actor side of LearnerService.
//
// EpisodeOutbox delivers finished episodes at least once; the learner's dedup makes that exactly
// once. Push puts an episode into a bounded in-memory queue; one background thread sends the oldest
// queued episodes in batches and keeps an episode queued until an Ack for it arrives (ACCEPTED or
// DUPLICATE: acknowledged; REJECTED: malformed, dropped and counted). A failed call (learner down,
// restarting, overloaded) is retried with exponential backoff and jitter, so a learner restart
// costs the actor nothing but latency. Queued episodes live only in this process: an actor that
// dies loses them (they were never acknowledged, so nothing is counted twice either).
//
// WeightWatcher keeps one WatchWeights stream open, reassembles the chunks into WeightSets and
// publishes each complete one for the acting loop to pick up between steps; a broken stream is
// reopened with backoff, asking only for versions newer than the one it holds.
#pragma once

#include <cstddef>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <optional>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "common/grpc/tls.h"
#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "grpcpp/channel.h"
#include "grpcpp/client_context.h"
#include "grpcpp/support/status.h"
#include "protocol/episode.h"
#include "proto/learner.grpc.pb.h"

namespace viper::actor {

// A channel to the learner (TLS per `security`): reconnects quickly after a restart (gRPC's
// default reconnect backoff grows to two minutes) and pings idle weight streams so a vanished
// learner is noticed. Accepts messages up to `max_receive_message_bytes` (weight chunks are at
// most 1 MiB).
std::shared_ptr<grpc::Channel> CreateLearnerChannel(
    const std::string& target, const ChannelSecurity& security = ChannelSecurity::Plaintext(),
    int max_receive_message_bytes = 4 << 20);

// Process-wide, once at start: glibc keeps freed blocks up to 32 MiB on its heap rather than
// mapping each anew, and returns free memory to the system only past 128 MiB. A process that
// receives weight versions (109 MB for Mistral-7B's LoRA, in gRPC read buffers of up to 4 MiB)
// otherwise page-faults and zeroes every buffer again; `viper bench intake`'s watchers took 7-15 %
// longer without it.
void KeepFreedReceiveBuffers();

struct RetryOptions {
  absl::Duration initial_backoff = absl::Milliseconds(50);
  absl::Duration max_backoff = absl::Seconds(5);
  double backoff_multiplier = 2.0;
  // Each wait is drawn uniformly from [backoff / 2, backoff], so actors that failed together do
  // not come back together.
  uint64_t jitter_seed = 0;  // 0: seeded from std::random_device

  absl::Status Validate() const;
};

struct EpisodeOutboxOptions {
  std::string auth_token;  // non-empty: sent as "authorization: Bearer <token>"
  // Asked why a call failed UNAVAILABLE (first failure of a streak, then every 20th); its answer
  // goes into the log line. Null: not asked.
  std::shared_ptr<TlsDiagnoser> tls_diagnoser;
  // Unacknowledged episodes held at most; Push waits for room or fails (see Push).
  size_t max_episodes = 256;
  size_t max_batch_episodes = 32;  // per SubmitEpisodes call
  // Serialized episode bytes per call; keep below the learner's max_receive_message_bytes. A single
  // episode larger than this is dropped as rejected (the learner would refuse it anyway).
  size_t max_batch_bytes = 16 << 20;
  absl::Duration call_deadline = absl::Seconds(10);
  // Push checks protocol::ValidateEpisode (off only in tests of the learner's REJECTED path).
  bool validate_on_push = true;
  RetryOptions retry;
  // One line per notable event (rejected episode, call failures). Empty: stderr.
  std::function<void(absl::string_view)> log;

  absl::Status Validate() const;
};

struct OutboxCounters {
  uint64_t pushed = 0;
  uint64_t sent = 0;        // episodes put on the wire, resends included
  uint64_t acked = 0;       // ACCEPTED or DUPLICATE
  uint64_t duplicates = 0;  // of acked: the learner already had it (a resend after a lost reply)
  uint64_t rejected = 0;    // REJECTED by the learner or too big to send; dropped
  uint64_t retries = 0;     // failed SubmitEpisodes calls that were retried
  uint64_t calls = 0;       // SubmitEpisodes calls made
};

class EpisodeOutbox {
 public:
  // Starts the sender thread. `options` should be valid; with invalid options every Push fails
  // with INVALID_ARGUMENT.
  EpisodeOutbox(std::shared_ptr<grpc::ChannelInterface> channel, EpisodeOutboxOptions options);
  ~EpisodeOutbox();  // Stop()
  EpisodeOutbox(const EpisodeOutbox&) = delete;
  EpisodeOutbox& operator=(const EpisodeOutbox&) = delete;

  // Queues `episode`. INVALID_ARGUMENT (not queued) when it fails protocol::ValidateEpisode, which the
  // learner would reject it for. When max_episodes are unacknowledged, waits up to `wait` for room
  // (the learner acknowledging older ones) and then returns RESOURCE_EXHAUSTED without queueing it;
  // the default, no wait, lets the acting loop decide whether to stall or drop. FAILED_PRECONDITION
  // after Stop().
  absl::Status Push(protocol::Episode episode, absl::Duration wait = absl::ZeroDuration());

  // Waits until every episode pushed so far is acknowledged or dropped; DEADLINE_EXCEEDED (with
  // the number still queued) after `timeout`.
  absl::Status Flush(absl::Duration timeout);

  // Ends the sender thread (an in-flight call is cancelled). Queued episodes stay unsent.
  // Idempotent.
  void Stop();

  size_t queued() const;  // unacknowledged
  OutboxCounters counters() const;

 private:
  // What the sender thread carries from one call to the next; only that thread touches it.
  struct SenderState {
    absl::Duration backoff;  // the wait before the next retry
    size_t batch_limit = 0;  // episodes per call; halved when the learner refuses a batch
    int failures_in_row = 0;
    std::string tls_reason;  // of the last failed call, when TLS explains it
  };

  // One call per turn: wait for episodes, build a request, send it, handle the acks or the error,
  // and back off after a failure.
  void SenderLoop();
  // Fills `batch` with the oldest queued episodes, at most `limit`; false when stopping.
  bool WaitForBatch(size_t limit, std::vector<const protocol::Episode*>* batch)
      ABSL_LOCKS_EXCLUDED(mu_);
  // The longest prefix of `batch` within max_batch_bytes; false when its first episode alone is
  // larger.
  bool BuildRequest(const std::vector<const protocol::Episode*>& batch,
                    learner::v1::SubmitRequest* request) const;
  // Sets the deadline and token and registers the call for Stop() to cancel; false when stopping.
  bool PrepareCall(grpc::ClientContext* context, size_t n) ABSL_LOCKS_EXCLUDED(mu_);
  // Applies the outcome of a call of `n` episodes; returns how long to back off before the next
  // call, or nullopt to send it at once.
  std::optional<absl::Duration> HandleCallResult(const grpc::Status& status,
                                                 const learner::v1::SubmitResponse& response,
                                                 size_t n, SenderState* state)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // One ack per episode sent, in order, each with a status.
  bool AcksMatchBatch(const learner::v1::SubmitResponse& response, size_t n) const
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Removes the `n` acknowledged episodes from the queue and counts them.
  void ApplyAcks(const learner::v1::SubmitResponse& response, size_t n)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // INVALID_ARGUMENT for the whole request: halve the batch, or drop a single episode.
  void HandleRefusedRequest(const grpc::Status& status, size_t n, SenderState* state)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Counts a failed call and returns the backoff to wait, growing the next one.
  absl::Duration CountFailedCall(const grpc::Status& status, size_t n, SenderState* state)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Drops the oldest queued episode as rejected; `why` ends the log line.
  void DropFront(absl::string_view why) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Sleeps for a jittered `backoff`, waking early on Stop(); false when stopping.
  bool Backoff(absl::Duration backoff);
  void Log(absl::string_view line) const;

  std::shared_ptr<grpc::ChannelInterface> channel_;  // polled while backing off
  std::unique_ptr<learner::v1::LearnerService::Stub> stub_;
  const EpisodeOutboxOptions options_;
  const absl::Status options_status_;

  mutable absl::Mutex mu_;
  absl::CondVar cv_;  // queue changed, or stopping
  // Oldest first; the sender's batch is always a prefix, removed once its acks arrive.
  std::deque<protocol::Episode> queue_ ABSL_GUARDED_BY(mu_);
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  grpc::ClientContext* in_flight_ ABSL_GUARDED_BY(mu_) = nullptr;
  OutboxCounters counters_ ABSL_GUARDED_BY(mu_);
  std::mt19937_64 rng_ ABSL_GUARDED_BY(mu_);

  absl::Mutex join_mu_;
  std::thread sender_ ABSL_GUARDED_BY(join_mu_);
};

struct WeightWatcherOptions {
  std::string auth_token;
  std::shared_ptr<TlsDiagnoser> tls_diagnoser;  // asked why a stream failed UNAVAILABLE; may be null
  std::string actor_id;       // optional, sent for the learner's logs
  int64_t have_version = -1;  // the version the actor starts with (-1: none)
  RetryOptions retry;
  std::function<void(absl::string_view)> log;  // empty: stderr

  absl::Status Validate() const;
};

struct WatcherCounters {
  uint64_t versions = 0;       // complete versions received
  uint64_t streams = 0;        // WatchWeights calls made
  uint64_t stream_errors = 0;  // streams that ended other than by Stop()
  uint64_t bad_chunks = 0;     // chunks that did not fit the version being assembled
};

class WeightWatcher {
 public:
  // Starts the stream thread.
  WeightWatcher(std::shared_ptr<grpc::ChannelInterface> channel, WeightWatcherOptions options);
  ~WeightWatcher();  // Stop()
  WeightWatcher(const WeightWatcher&) = delete;
  WeightWatcher& operator=(const WeightWatcher&) = delete;

  // The newest complete version received; null until the first. Lock-free (atomic load), so the
  // acting loop may call it every step.
  std::shared_ptr<const protocol::WeightSet> Latest() const;
  int64_t latest_version() const;  // -1 until the first, or options.have_version

  // Latest() once its version is >= `version`; DEADLINE_EXCEEDED after `timeout`, CANCELLED after
  // Stop().
  absl::StatusOr<std::shared_ptr<const protocol::WeightSet>> WaitForVersion(int64_t version,
                                                                      absl::Duration timeout);

  void Stop();  // cancels the stream and ends the thread; idempotent
  WatcherCounters counters() const;

 private:
  void StreamLoop();
  bool Backoff(absl::Duration backoff);
  void Log(absl::string_view line) const;

  std::shared_ptr<grpc::ChannelInterface> channel_;  // polled while backing off
  std::unique_ptr<learner::v1::LearnerService::Stub> stub_;
  const WeightWatcherOptions options_;

  std::shared_ptr<const protocol::WeightSet> latest_;  // std::atomic_load / std::atomic_store only

  mutable absl::Mutex mu_;
  absl::CondVar cv_;  // new version, or stopping
  int64_t version_ ABSL_GUARDED_BY(mu_) = -1;
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  grpc::ClientContext* in_flight_ ABSL_GUARDED_BY(mu_) = nullptr;
  WatcherCounters counters_ ABSL_GUARDED_BY(mu_);
  std::mt19937_64 rng_ ABSL_GUARDED_BY(mu_);

  absl::Mutex join_mu_;
  std::thread thread_ ABSL_GUARDED_BY(join_mu_);
};

}  // namespace viper::actor
