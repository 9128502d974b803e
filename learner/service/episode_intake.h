// The learner's episode intake: validates and deduplicates submitted episodes, makes every accepted
// one durable in a write-ahead log before it is acknowledged, and hands them to the training loop
// in log order. Together with the checkpointed consumed_offset() this gives invariant 2: an
// acknowledged episode is trained on once, across actor retries and learner restarts.
//
// Restart protocol. The learner's checkpoint stores consumed_offset() as of the episodes its last
// saved update used. Open(run_dir, that offset) replays the log: records ending at or before the
// offset only rebuild the dedup set (they were trained on), later records become pending again
// (they were acknowledged but their update was lost with the crash).
//
// Log format (<run_dir>/episodes.wal, little-endian):
//   header: "VIPERWAL", u32 format (1), u32 0, i64 logical_base, i64 min_consumed, u32 crc32c
//   record: u32 payload length, u32 crc32c(length bytes), u32 crc32c(payload), payload
//           (a serialized learner.v1.WalRecord)
// Offsets are logical: physical position + logical_base - header size, so compaction (which drops
// consumed records) keeps the offsets of the surviving records and old checkpoints stay valid.
// The checksum over the length tells a torn tail (a crash mid-append: the record runs past the end
// of the file or only zeros follow) from corruption in the middle of the file.
#pragma once

#include <cstddef>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_set.h"
#include "absl/hash/hash.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "common/metrics/metrics.h"
#include "protocol/episode.h"

namespace viper::learner {

inline constexpr char kEpisodeWalFileName[] = "episodes.wal";
// Bigger records are corruption: a valid episode (1000 steps of 512 candidates) stays below this.
inline constexpr uint32_t kMaxWalRecordBytes = 256u << 20;

struct EpisodeIntakeOptions {
  // Non-null: counts into viper_learner_episodes_received_total{result="accepted|duplicate|
  // rejected"} and sets viper_learner_episodes_pending.
  MetricsRegistry* metrics = nullptr;
  // fdatasync once per Accept before acknowledging. Only tests that do not simulate crashes of the
  // machine may turn it off.
  bool sync = true;
  // Open: a record in the middle of the log whose payload checksum fails (its length is intact) is
  // skipped and counted instead of failing Open with DATA_LOSS. Off by default: skipping loses an
  // acknowledged episode, which an operator should decide.
  bool skip_corrupt_records = false;
  // Accept refuses new episodes (UNAVAILABLE, so actors keep and resend them) while the log's
  // filesystem has less than this free: the room the learner's checkpoints, ledger and metrics
  // need. 0: no reserve.
  uint64_t min_free_bytes = 0;
  // Receives one line per notable event (torn tail dropped, corrupt record skipped, compaction).
  // Empty: stderr.
  std::function<void(absl::string_view)> log;
};

enum class AckStatus { kAccepted, kDuplicate, kRejected };
absl::string_view AckStatusName(AckStatus status);  // "accepted", "duplicate", "rejected"

struct EpisodeAck {
  protocol::EpisodeId id;
  AckStatus status = AckStatus::kRejected;
  std::string reason;  // kRejected: why (ValidateEpisode's message)
};

struct IntakeCounters {
  uint64_t accepted = 0;           // by Accept since Open
  uint64_t duplicates = 0;         // already stored (before or earlier in the same batch)
  uint64_t rejected = 0;           // malformed
  uint64_t pending = 0;            // stored, not yet handed out
  uint64_t taken = 0;              // handed out by Take/TakeAll since Open
  uint64_t replayed_pending = 0;   // Open: records after consumed_offset
  uint64_t replayed_consumed = 0;  // Open: episode ids before consumed_offset
  uint64_t truncated_bytes = 0;    // Open: torn tail dropped
  uint64_t corrupt_records_skipped = 0;
};

struct EpisodeIdHash {
  size_t operator()(const protocol::EpisodeId& id) const {
    return absl::HashOf(id.actor_id, id.incarnation, id.seq);
  }
};

class EpisodeIntake {
 public:
  // Opens (creating when absent, with the folder) <run_dir>/episodes.wal and replays it against
  // `consumed_offset` (0 for a new run). Errors: FAILED_PRECONDITION when the offset is not a
  // record boundary of the log, lies beyond its end or before its compaction point (wrong run
  // folder or checkpoint) or while another intake holds the log; DATA_LOSS for a corrupt record
  // with valid data after it (see skip_corrupt_records) or a bad header; the OS error for I/O. A
  // torn last record is truncated and logged.
  static absl::StatusOr<std::unique_ptr<EpisodeIntake>> Open(const std::string& run_dir,
                                                             uint64_t consumed_offset,
                                                             EpisodeIntakeOptions options = {});
  ~EpisodeIntake();
  EpisodeIntake(const EpisodeIntake&) = delete;
  EpisodeIntake& operator=(const EpisodeIntake&) = delete;

  // One ack per episode, in order. Valid new episodes are appended to the log and synced before
  // this returns. A non-OK status means nothing of this call was stored or acknowledged (the log
  // could not be written; the client should resend later). After a failed sync the intake refuses
  // every later Accept (the kernel may have dropped the data; restart and replay instead).
  // Thread-safe; calls are serialized.
  absl::StatusOr<std::vector<EpisodeAck>> Accept(std::vector<protocol::Episode> episodes);

  // Hands out pending episodes oldest first (log order) and advances consumed_offset() past them.
  std::vector<protocol::Episode> TakeAll();
  std::vector<protocol::Episode> Take(size_t max);

  // Log offset up to which episodes have been handed out; store it with the checkpoint.
  uint64_t consumed_offset() const;
  // Log offset after the last record.
  uint64_t end_offset() const;
  size_t pending() const;
  IntakeCounters counters() const;
  const std::string& wal_path() const { return path_; }

  // Rewrites the log without the records before `checkpointed_offset` (an offset a durable
  // checkpoint holds, <= consumed_offset()); their ids stay as compact "seen" records so resends
  // are still recognised. Atomic (temp file + rename); offsets of the kept records do not change.
  // Checkpoints older than `checkpointed_offset` can no longer be opened against the log.
  absl::Status Compact(uint64_t checkpointed_offset);

 private:
  struct Pending {
    protocol::Episode episode;
    int64_t end = 0;  // logical offset after its record
  };
  struct ReplayResult;

  EpisodeIntake(std::string path, EpisodeIntakeOptions options);
  // Open's replay of the log, in steps: open and lock it, read its header, scan the records
  // (rebuilding seen_, pending_ and the replay counters), check consumed_offset against them and
  // drop a torn tail.
  absl::Status Replay(uint64_t consumed_offset);
  // Opens and locks the log, writing the header of a new one; returns the file size.
  absl::StatusOr<int64_t> OpenLog() ABSL_EXCLUSIVE_LOCKS_REQUIRED(write_mu_);
  // Validates the file header and sets delta_ and min_consumed_ from it.
  absl::Status ReadLogHeader() ABSL_EXCLUSIVE_LOCKS_REQUIRED(write_mu_, mu_);
  // Reads the records of a file of `size` bytes up to the end or a torn tail.
  absl::StatusOr<ReplayResult> ScanRecords(int64_t size, int64_t consumed)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(write_mu_, mu_);
  // A record in the middle of the log whose payload fails its checksum (`at`: logical offset):
  // DATA_LOSS unless options_.skip_corrupt_records, else logged and counted.
  absl::Status SkipCorruptRecord(int64_t at, int64_t record_size)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Adds an intact record spanning logical offsets [at, end) to seen_ and, when it lies after
  // `consumed`, to pending_; FAILED_PRECONDITION when `consumed` falls inside it.
  absl::Status RestoreRecord(const std::string& payload, int64_t at, int64_t end, int64_t consumed)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // FAILED_PRECONDITION unless `consumed` is a record boundary of the intact part of the log.
  absl::Status CheckConsumedOffset(int64_t consumed, const ReplayResult& scan) const
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Truncates the file at `torn_at` (a file position) and counts the bytes dropped.
  absl::Status DropTornTail(int64_t torn_at, int64_t size)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(write_mu_, mu_);
  void Log(absl::string_view line) const;
  void UpdatePendingGauge() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  const std::string path_;
  const EpisodeIntakeOptions options_;
  bool refusing_for_space_ ABSL_GUARDED_BY(write_mu_) = false;  // below min_free_bytes
  Counter* accepted_metric_ = nullptr;
  Counter* duplicate_metric_ = nullptr;
  Counter* rejected_metric_ = nullptr;
  Gauge* pending_metric_ = nullptr;

  // Serializes Accept and Compact: the log has one writer, so the dedup check, the append and the
  // insertion into pending_ happen as one step and pending_ stays in log order.
  absl::Mutex write_mu_ ABSL_ACQUIRED_BEFORE(mu_);
  int fd_ ABSL_GUARDED_BY(write_mu_) = -1;
  int64_t physical_end_ ABSL_GUARDED_BY(write_mu_) = 0;
  absl::Status broken_ ABSL_GUARDED_BY(write_mu_);

  // Everything the training loop touches, held only briefly (never across file I/O).
  mutable absl::Mutex mu_;
  int64_t delta_ ABSL_GUARDED_BY(mu_) = 0;  // logical - physical offset
  int64_t min_consumed_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t consumed_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t end_ ABSL_GUARDED_BY(mu_) = 0;
  absl::flat_hash_set<protocol::EpisodeId, EpisodeIdHash> seen_ ABSL_GUARDED_BY(mu_);
  std::deque<Pending> pending_ ABSL_GUARDED_BY(mu_);
  IntakeCounters counters_ ABSL_GUARDED_BY(mu_);
};

}  // namespace viper::learner
