#include "learner/service/episode_intake.h"

#include <sys/statvfs.h>

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <utility>

#include "absl/strings/str_cat.h"
#include "common/file_io.h"
#include "env/catalog.h"
#include "protocol/episode_codec.h"
#include "proto/learner.pb.h"

namespace viper::learner {
namespace {

constexpr char kMagic[8] = {'V', 'I', 'P', 'E', 'R', 'W', 'A', 'L'};
constexpr uint32_t kFormat = 1;
constexpr int64_t kHeaderSize = 8 + 4 + 4 + 8 + 8 + 4;
constexpr int64_t kRecordHeaderSize = 12;
// Ids per "seen" record written by Compact; keeps each record a few MiB.
constexpr size_t kIdsPerSeenRecord = 50000;

void PutU32(std::string* out, uint32_t v) {
  for (int i = 0; i < 4; ++i) out->push_back(static_cast<char>((v >> (8 * i)) & 0xff));
}
void PutU64(std::string* out, uint64_t v) {
  for (int i = 0; i < 8; ++i) out->push_back(static_cast<char>((v >> (8 * i)) & 0xff));
}
uint32_t GetU32(const char* p) {
  uint32_t v = 0;
  for (int i = 0; i < 4; ++i) v |= uint32_t{static_cast<unsigned char>(p[i])} << (8 * i);
  return v;
}
uint64_t GetU64(const char* p) {
  uint64_t v = 0;
  for (int i = 0; i < 8; ++i) v |= uint64_t{static_cast<unsigned char>(p[i])} << (8 * i);
  return v;
}

std::string EncodeHeader(int64_t logical_base, int64_t min_consumed) {
  std::string h(kMagic, sizeof(kMagic));
  PutU32(&h, kFormat);
  PutU32(&h, 0);
  PutU64(&h, static_cast<uint64_t>(logical_base));
  PutU64(&h, static_cast<uint64_t>(min_consumed));
  PutU32(&h, Crc32c(h));
  return h;
}

// Appends one framed record.
void AppendRecord(const v1::WalRecord& record, std::string* out) {
  const std::string payload = record.SerializeAsString();
  std::string len;
  PutU32(&len, static_cast<uint32_t>(payload.size()));
  out->append(len);
  PutU32(out, Crc32c(len));
  PutU32(out, Crc32c(payload));
  out->append(payload);
}

absl::Status Errno(int err, absl::string_view what, const std::string& path) {
  return absl::ErrnoToStatus(err, absl::StrCat(what, " ", path));
}

// Reads exactly `size` bytes at `offset` (the caller knows the file is that long).
absl::Status PReadAll(int fd, int64_t offset, size_t size, std::string* out,
                      const std::string& path) {
  out->resize(size);
  size_t done = 0;
  while (done < size) {
    const ssize_t n = ::pread(fd, out->data() + done, size - done, offset + done);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) return Errno(errno, "cannot read", path);
    if (n == 0) return absl::DataLossError(absl::StrCat(path, " shrank while being read"));
    done += static_cast<size_t>(n);
  }
  return absl::OkStatus();
}

absl::Status SyncFd(int fd, const std::string& path) {
  if (::fdatasync(fd) != 0) return Errno(errno, "cannot sync", path);
  return absl::OkStatus();
}

// A new or renamed file is durable only once its directory entry is.
absl::Status SyncDir(const std::string& file_path) {
  const std::string dir = std::filesystem::path(file_path).parent_path().string();
  bool open_failed = false;
  const int err = SyncPath(dir.empty() ? "." : dir, /*directory=*/true, &open_failed);
  if (err != 0) {
    return Errno(err, open_failed ? "cannot open directory" : "cannot sync directory", dir);
  }
  return absl::OkStatus();
}

// Two learners appending to one log would interleave records and each hand out the other's
// episodes; the lock (released when the descriptor closes) makes the second one fail instead.
absl::Status LockFile(int fd, const std::string& path) {
  const int err = TryLockExclusive(fd);
  if (err == 0) return absl::OkStatus();
  if (err == EWOULDBLOCK) {
    return absl::FailedPreconditionError(
        absl::StrCat(path, " is in use by another episode intake (another learner on this run?)"));
  }
  return Errno(err, "cannot lock", path);
}

absl::StatusOr<int64_t> FileSize(int fd, const std::string& path) {
  struct stat st;
  if (::fstat(fd, &st) != 0) return Errno(errno, "cannot stat", path);
  return static_cast<int64_t>(st.st_size);
}

// True when bytes [from, size) of the file are all zero: what a crash leaves when the file length
// reached the disk but the data did not.
absl::StatusOr<bool> AllZeroFrom(int fd, int64_t from, int64_t size, const std::string& path) {
  std::string buf;
  for (int64_t pos = from; pos < size;) {
    const size_t n = static_cast<size_t>(std::min<int64_t>(size - pos, 1 << 20));
    if (absl::Status s = PReadAll(fd, pos, n, &buf, path); !s.ok()) return s;
    if (std::any_of(buf.begin(), buf.end(), [](char c) { return c != 0; })) return false;
    pos += static_cast<int64_t>(n);
  }
  return true;
}

// One framed record as read back.
struct RawRecord {
  enum Kind { kOk, kTorn, kCorruptLength, kCorruptPayload } kind = kOk;
  int64_t size = 0;  // header + payload, when the length is trustworthy
  std::string payload;
};

absl::StatusOr<RawRecord> ReadRecord(int fd, int64_t pos, int64_t file_size,
                                     const std::string& path) {
  RawRecord r;
  if (file_size - pos < kRecordHeaderSize) {
    r.kind = RawRecord::kTorn;
    return r;
  }
  std::string header;
  if (absl::Status s = PReadAll(fd, pos, kRecordHeaderSize, &header, path); !s.ok()) return s;
  const uint32_t len = GetU32(header.data());
  if (Crc32c(absl::string_view(header.data(), 4)) != GetU32(header.data() + 4) ||
      len > kMaxWalRecordBytes) {
    r.kind = RawRecord::kCorruptLength;
    return r;
  }
  r.size = kRecordHeaderSize + len;
  if (pos + r.size > file_size) {
    r.kind = RawRecord::kTorn;
    return r;
  }
  if (absl::Status s = PReadAll(fd, pos + kRecordHeaderSize, len, &r.payload, path); !s.ok()) {
    return s;
  }
  if (Crc32c(r.payload) != GetU32(header.data() + 8)) r.kind = RawRecord::kCorruptPayload;
  return r;
}

// Whether damage to record `r` at file position `pos` is a torn last record (a crash mid-append,
// never acknowledged, safe to drop). DATA_LOSS when a corrupt length hides data after it.
absl::StatusOr<bool> IsTornTail(int fd, const RawRecord& r, int64_t pos, int64_t file_size,
                                int64_t delta, const std::string& path) {
  switch (r.kind) {
    case RawRecord::kOk:
      return false;
    case RawRecord::kTorn:
      return true;
    case RawRecord::kCorruptLength: {
      // Only zeros after it: the file length reached the disk but the record did not.
      absl::StatusOr<bool> zeros = AllZeroFrom(fd, pos, file_size, path);
      if (!zeros.ok()) return zeros.status();
      if (*zeros) return true;
      return absl::DataLossError(absl::StrCat(
          path, ": record at offset ", pos + delta, " (file byte ", pos, ") has a corrupt length; ",
          file_size - pos, " bytes of the log follow and cannot be read"));
    }
    case RawRecord::kCorruptPayload:
      return pos + r.size == file_size;  // the last record, written when the crash came
  }
  return false;
}

}  // namespace


absl::string_view AckStatusName(AckStatus status) {
  switch (status) {
    case AckStatus::kAccepted:
      return "accepted";
    case AckStatus::kDuplicate:
      return "duplicate";
    case AckStatus::kRejected:
      return "rejected";
  }
  return "rejected";
}

EpisodeIntake::EpisodeIntake(std::string path, EpisodeIntakeOptions options)
    : path_(std::move(path)), options_(std::move(options)) {}

EpisodeIntake::~EpisodeIntake() {
  absl::MutexLock lock(&write_mu_);
  if (fd_ >= 0) ::close(fd_);
}

void EpisodeIntake::Log(absl::string_view line) const {
  if (options_.log) {
    options_.log(line);
  } else {
    std::fprintf(stderr, "episode_intake: %.*s\n", static_cast<int>(line.size()), line.data());
  }
}

void EpisodeIntake::UpdatePendingGauge() {
  if (pending_metric_ != nullptr) pending_metric_->Set(static_cast<double>(pending_.size()));
}

absl::StatusOr<std::unique_ptr<EpisodeIntake>> EpisodeIntake::Open(const std::string& run_dir,
                                                                   uint64_t consumed_offset,
                                                                   EpisodeIntakeOptions options) {
  std::error_code ec;
  std::filesystem::create_directories(run_dir, ec);
  if (ec) {
    return absl::UnavailableError(absl::StrCat("cannot create ", run_dir, ": ", ec.message()));
  }
  std::unique_ptr<EpisodeIntake> intake(new EpisodeIntake(
      (std::filesystem::path(run_dir) / kEpisodeWalFileName).string(), std::move(options)));
  if (MetricsRegistry* registry = intake->options_.metrics; registry != nullptr) {
    absl::StatusOr<CounterFamily*> received =
        registry->AddCounter("viper_learner_episodes_received_total",
                             "Episodes submitted to the learner, by result.", {"result"});
    if (!received.ok()) return received.status();
    absl::StatusOr<GaugeFamily*> pending = registry->AddGauge(
        "viper_learner_episodes_pending", "Stored episodes not yet handed to training.");
    if (!pending.ok()) return pending.status();
    intake->accepted_metric_ = (*received)->WithLabels({"accepted"});
    intake->duplicate_metric_ = (*received)->WithLabels({"duplicate"});
    intake->rejected_metric_ = (*received)->WithLabels({"rejected"});
    intake->pending_metric_ = (*pending)->Get();
  }
  if (absl::Status s = intake->Replay(consumed_offset); !s.ok()) return s;
  return intake;
}

// Where the scan of the log's records stopped.
struct EpisodeIntake::ReplayResult {
  int64_t end = kHeaderSize;  // file position after the last intact record
  bool torn = false;          // a torn record starts at `end` and runs to the end of the file
  bool boundary = false;      // consumed_offset is the log's start or the end of a record
};

absl::Status EpisodeIntake::Replay(uint64_t consumed_offset) {
  absl::MutexLock write_lock(&write_mu_);
  absl::MutexLock lock(&mu_);
  absl::StatusOr<int64_t> size = OpenLog();
  if (!size.ok()) return size.status();
  if (absl::Status s = ReadLogHeader(); !s.ok()) return s;
  const int64_t consumed = static_cast<int64_t>(consumed_offset);
  if (consumed < min_consumed_) {
    return absl::FailedPreconditionError(absl::StrCat(
        path_, ": consumed_offset ", consumed, " is before the log's compaction point ",
        min_consumed_, " (a checkpoint older than the last compaction, or another run's folder)"));
  }
  absl::StatusOr<ReplayResult> scan = ScanRecords(*size, consumed);
  if (!scan.ok()) return scan.status();
  // Checked before truncating, so a wrong checkpoint leaves the log as it was.
  if (absl::Status s = CheckConsumedOffset(consumed, *scan); !s.ok()) return s;
  if (scan->torn) {
    if (absl::Status s = DropTornTail(scan->end, *size); !s.ok()) return s;
  }
  physical_end_ = scan->end;
  end_ = scan->end + delta_;
  consumed_ = consumed;
  counters_.pending = pending_.size();
  UpdatePendingGauge();
  return absl::OkStatus();
}

absl::StatusOr<int64_t> EpisodeIntake::OpenLog() {
  fd_ = ::open(path_.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd_ < 0) return Errno(errno, "cannot open", path_);
  if (absl::Status s = LockFile(fd_, path_); !s.ok()) return s;
  absl::StatusOr<int64_t> size = FileSize(fd_, path_);
  if (!size.ok()) return size.status();
  if (*size >= kHeaderSize) return *size;
  // New log, or one whose creation was cut short (nothing in it was ever acknowledged).
  if (*size > 0) Log(absl::StrCat(path_, ": rewriting a header cut short by a crash"));
  if (::ftruncate(fd_, 0) != 0) return Errno(errno, "cannot truncate", path_);
  if (absl::Status s = WriteAllAt(fd_, EncodeHeader(0, 0), 0, path_); !s.ok()) return s;
  if (absl::Status s = SyncFd(fd_, path_); !s.ok()) return s;
  if (absl::Status s = SyncDir(path_); !s.ok()) return s;
  return kHeaderSize;
}

absl::Status EpisodeIntake::ReadLogHeader() {
  std::string header;
  if (absl::Status s = PReadAll(fd_, 0, kHeaderSize, &header, path_); !s.ok()) return s;
  if (std::memcmp(header.data(), kMagic, sizeof(kMagic)) != 0 ||
      Crc32c(absl::string_view(header.data(), kHeaderSize - 4)) !=
          GetU32(header.data() + kHeaderSize - 4)) {
    return absl::DataLossError(
        absl::StrCat(path_, " does not start with a valid episode log header"));
  }
  if (GetU32(header.data() + 8) != kFormat) {
    return absl::DataLossError(absl::StrCat(path_, " has log format ", GetU32(header.data() + 8),
                                            ", this build reads ", kFormat));
  }
  delta_ = static_cast<int64_t>(GetU64(header.data() + 16)) - kHeaderSize;
  min_consumed_ = static_cast<int64_t>(GetU64(header.data() + 24));
  return absl::OkStatus();
}

absl::StatusOr<EpisodeIntake::ReplayResult> EpisodeIntake::ScanRecords(int64_t size,
                                                                       int64_t consumed) {
  ReplayResult scan;
  scan.boundary = consumed == kHeaderSize + delta_;
  while (scan.end < size) {
    absl::StatusOr<RawRecord> r = ReadRecord(fd_, scan.end, size, path_);
    if (!r.ok()) return r.status();
    absl::StatusOr<bool> torn = IsTornTail(fd_, *r, scan.end, size, delta_, path_);
    if (!torn.ok()) return torn.status();
    if (*torn) {
      scan.torn = true;
      break;
    }
    const int64_t at = scan.end + delta_;
    absl::Status s = r->kind == RawRecord::kCorruptPayload
                         ? SkipCorruptRecord(at, r->size)
                         : RestoreRecord(r->payload, at, at + r->size, consumed);
    if (!s.ok()) return s;
    scan.end += r->size;
    scan.boundary = scan.boundary || consumed == scan.end + delta_;
  }
  return scan;
}

absl::Status EpisodeIntake::SkipCorruptRecord(int64_t at, int64_t record_size) {
  if (!options_.skip_corrupt_records) {
    return absl::DataLossError(absl::StrCat(
        path_, ": record at offset ", at, " (", record_size,
        " bytes) fails its checksum and valid records follow; an acknowledged episode is "
        "damaged (set skip_corrupt_records to drop it and continue)"));
  }
  Log(absl::StrCat(path_, ": skipping corrupt record at offset ", at, " (", record_size,
                   " bytes)"));
  ++counters_.corrupt_records_skipped;
  return absl::OkStatus();
}

absl::Status EpisodeIntake::RestoreRecord(const std::string& payload, int64_t at, int64_t end,
                                          int64_t consumed) {
  v1::WalRecord record;
  if (!record.ParseFromString(payload)) {
    return absl::DataLossError(absl::StrCat(path_, ": record at offset ", at,
                                            " passes its checksum but is not a WalRecord"));
  }
  if (record.has_seen()) {
    for (const v1::EpisodeId& id : record.seen().ids()) seen_.insert(protocol::FromProto(id));
  } else if (record.has_episode()) {
    protocol::EpisodeId id = protocol::FromProto(record.episode().id());
    if (end <= consumed) {  // trained on before the checkpoint: only remembered for dedup
      if (seen_.insert(std::move(id)).second) ++counters_.replayed_consumed;
    } else if (at >= consumed) {  // acknowledged, but its update was lost: pending again
      if (seen_.insert(std::move(id)).second) {
        pending_.push_back(Pending{protocol::FromProto(std::move(*record.mutable_episode())), end});
        ++counters_.replayed_pending;
      }
    } else {
      return absl::FailedPreconditionError(
          absl::StrCat(path_, ": consumed_offset ", consumed, " falls inside the record at ", at,
                       "..", end, " (not an offset this log handed out)"));
    }
  }
  return absl::OkStatus();
}

absl::Status EpisodeIntake::CheckConsumedOffset(int64_t consumed, const ReplayResult& scan) const {
  const int64_t valid_end = scan.end + delta_;
  if (consumed > valid_end || !scan.boundary) {
    return absl::FailedPreconditionError(
        absl::StrCat(path_, ": consumed_offset ", consumed,
                     consumed > valid_end ? " is beyond the end of the log at "
                                          : " is not a record boundary of the log ending at ",
                     valid_end, " (wrong run folder or checkpoint?)"));
  }
  return absl::OkStatus();
}

absl::Status EpisodeIntake::DropTornTail(int64_t torn_at, int64_t size) {
  Log(absl::StrCat(path_, ": dropping a torn record at offset ", torn_at + delta_, " (",
                   size - torn_at,
                   " bytes, written when the learner stopped mid-append; never acknowledged)"));
  if (::ftruncate(fd_, torn_at) != 0) return Errno(errno, "cannot truncate", path_);
  if (absl::Status s = SyncFd(fd_, path_); !s.ok()) return s;
  counters_.truncated_bytes = static_cast<uint64_t>(size - torn_at);
  return absl::OkStatus();
}

absl::StatusOr<std::vector<EpisodeAck>> EpisodeIntake::Accept(std::vector<protocol::Episode> episodes) {
  std::vector<EpisodeAck> acks(episodes.size());
  std::vector<bool> valid(episodes.size());
  for (size_t i = 0; i < episodes.size(); ++i) {
    acks[i].id = episodes[i].id;
    absl::Status s = protocol::ValidateEpisode(episodes[i]);
    // The task type becomes a metrics label and a key of per-task statistics: only the
    // environment's own six are taken, so no peer can create labels or state at will.
    env::TaskType type;
    if (s.ok() && !env::ParseTaskType(episodes[i].task_type, &type)) {
      s = absl::InvalidArgumentError(absl::StrCat("task_type '", episodes[i].task_type,
                                                  "' is not one of the environment's task types"));
    }
    valid[i] = s.ok();
    if (!s.ok()) acks[i].reason = std::string(s.message());
  }

  absl::MutexLock write_lock(&write_mu_);
  if (!broken_.ok()) return broken_;
  {
    // seen_ only changes under write_mu_, which this call holds, so the answer stays valid after
    // mu_ is released; the training loop's Take is not kept waiting while records are encoded.
    absl::flat_hash_set<protocol::EpisodeId, EpisodeIdHash> in_batch;
    absl::ReaderMutexLock lock(&mu_);
    for (size_t i = 0; i < episodes.size(); ++i) {
      if (!valid[i]) continue;
      const bool duplicate =
          seen_.contains(episodes[i].id) || !in_batch.insert(episodes[i].id).second;
      acks[i].status = duplicate ? AckStatus::kDuplicate : AckStatus::kAccepted;
    }
  }
  if (options_.min_free_bytes > 0) {
    struct statvfs fs;
    if (::fstatvfs(fd_, &fs) == 0) {
      const uint64_t free_bytes = static_cast<uint64_t>(fs.f_bavail) * fs.f_frsize;
      if (free_bytes < options_.min_free_bytes) {
        const std::string why = absl::StrCat(
            "the disk of ", path_, " has ", free_bytes >> 10, " KiB free, below the learner's reserve of ",
            options_.min_free_bytes >> 10, " KiB (learner.min_free_mb): episodes are refused until space is freed");
        if (!refusing_for_space_) Log(absl::StrCat("learner: ", why));
        refusing_for_space_ = true;
        return absl::UnavailableError(why);
      }
      if (refusing_for_space_) Log("learner: space again: episodes are taken again");
      refusing_for_space_ = false;
    }
  }
  // Records of the new episodes back to back, and where each ends within `buf`.
  std::string buf;
  std::vector<std::pair<size_t, int64_t>> stored;
  for (size_t i = 0; i < episodes.size(); ++i) {
    if (acks[i].status != AckStatus::kAccepted) continue;
    v1::WalRecord record;
    protocol::ToProto(episodes[i], record.mutable_episode());
    AppendRecord(record, &buf);
    stored.emplace_back(i, static_cast<int64_t>(buf.size()));
  }
  if (!buf.empty()) {
    if (absl::Status s = WriteAllAt(fd_, buf, physical_end_, path_); !s.ok()) {
      // Take back what reached the file so the next append starts on a record boundary.
      if (::ftruncate(fd_, physical_end_) != 0) {
        broken_ = absl::DataLossError(
            absl::StrCat(path_, ": a failed append could not be undone; restart the learner"));
      }
      return absl::UnavailableError(absl::StrCat("episode log: ", s.message()));
    }
    if (options_.sync) {
      if (absl::Status s = SyncFd(fd_, path_); !s.ok()) {
        // After a failed fdatasync the kernel may have dropped the pages and cleared the error;
        // nothing written since can be trusted, so stop here and let a restart replay the log.
        broken_ = absl::DataLossError(
            absl::StrCat(path_, ": sync failed (", s.message(), "); restart the learner"));
        return broken_;
      }
    }
  }
  uint64_t accepted = 0, duplicates = 0, rejected = 0;
  {
    absl::MutexLock lock(&mu_);
    const int64_t base = physical_end_ + delta_;
    for (const auto& [i, rel_end] : stored) {
      seen_.insert(episodes[i].id);
      pending_.push_back(Pending{std::move(episodes[i]), base + rel_end});
    }
    physical_end_ += static_cast<int64_t>(buf.size());
    end_ = physical_end_ + delta_;
    for (const EpisodeAck& a : acks) {
      if (a.status == AckStatus::kAccepted) ++accepted;
      if (a.status == AckStatus::kDuplicate) ++duplicates;
      if (a.status == AckStatus::kRejected) ++rejected;
    }
    counters_.accepted += accepted;
    counters_.duplicates += duplicates;
    counters_.rejected += rejected;
    counters_.pending = pending_.size();
    UpdatePendingGauge();
  }
  if (accepted_metric_ != nullptr) {
    accepted_metric_->Increment(static_cast<double>(accepted));
    duplicate_metric_->Increment(static_cast<double>(duplicates));
    rejected_metric_->Increment(static_cast<double>(rejected));
  }
  return acks;
}

std::vector<protocol::Episode> EpisodeIntake::Take(size_t max) {
  absl::MutexLock lock(&mu_);
  const size_t n = std::min(max, pending_.size());
  std::vector<protocol::Episode> out;
  out.reserve(n);
  for (size_t i = 0; i < n; ++i) {
    consumed_ = pending_.front().end;
    out.push_back(std::move(pending_.front().episode));
    pending_.pop_front();
  }
  counters_.taken += n;
  counters_.pending = pending_.size();
  UpdatePendingGauge();
  return out;
}

std::vector<protocol::Episode> EpisodeIntake::TakeAll() { return Take(static_cast<size_t>(-1)); }

uint64_t EpisodeIntake::consumed_offset() const {
  absl::MutexLock lock(&mu_);
  return static_cast<uint64_t>(consumed_);
}

uint64_t EpisodeIntake::end_offset() const {
  absl::MutexLock lock(&mu_);
  return static_cast<uint64_t>(end_);
}

size_t EpisodeIntake::pending() const {
  absl::MutexLock lock(&mu_);
  return pending_.size();
}

IntakeCounters EpisodeIntake::counters() const {
  absl::MutexLock lock(&mu_);
  return counters_;
}

absl::Status EpisodeIntake::Compact(uint64_t checkpointed_offset) {
  absl::MutexLock write_lock(&write_mu_);
  if (!broken_.ok()) return broken_;
  const int64_t c = static_cast<int64_t>(checkpointed_offset);
  int64_t delta;
  {
    absl::ReaderMutexLock lock(&mu_);
    if (c > consumed_ || c < min_consumed_) {
      return absl::FailedPreconditionError(
          absl::StrCat("Compact(", c, "): the offset must lie between the last compaction point ",
                       min_consumed_, " and consumed_offset ", consumed_));
    }
    if (c == min_consumed_) return absl::OkStatus();
    delta = delta_;
  }
  // Ids of everything before `c`, and the file position of the first record kept.
  v1::SeenIds ids;
  int64_t keep_from = -1;
  for (int64_t pos = kHeaderSize; pos < physical_end_;) {
    absl::StatusOr<RawRecord> r = ReadRecord(fd_, pos, physical_end_, path_);
    if (!r.ok()) return r.status();
    if (r->kind != RawRecord::kOk) {
      return absl::DataLossError(
          absl::StrCat(path_, ": record at offset ", pos + delta, " is damaged; not compacting"));
    }
    if (pos + delta == c) {
      keep_from = pos;
      break;
    }
    if (pos + delta > c) {
      return absl::FailedPreconditionError(
          absl::StrCat("Compact(", c, "): not a record boundary of ", path_));
    }
    v1::WalRecord record;
    if (!record.ParseFromString(r->payload)) {
      return absl::DataLossError(
          absl::StrCat(path_, ": record at offset ", pos + delta, " is not a WalRecord"));
    }
    if (record.has_episode()) {
      *ids.add_ids() = record.episode().id();
    } else if (record.has_seen()) {
      for (const v1::EpisodeId& id : record.seen().ids()) *ids.add_ids() = id;
    }
    pos += r->size;
  }
  if (keep_from < 0) keep_from = physical_end_;  // c is the end of the log

  std::string prefix;
  for (int start = 0; start < ids.ids_size(); start += kIdsPerSeenRecord) {
    v1::WalRecord record;
    const int stop = std::min<int>(ids.ids_size(), start + kIdsPerSeenRecord);
    for (int k = start; k < stop; ++k) *record.mutable_seen()->add_ids() = ids.ids(k);
    AppendRecord(record, &prefix);
  }
  const int64_t new_base = c - static_cast<int64_t>(prefix.size());
  prefix.insert(0, EncodeHeader(new_base, c));

  const std::string tmp = path_ + ".compact.tmp";
  const int out = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (out < 0) return Errno(errno, "cannot create", tmp);
  auto fail = [&](absl::Status s) {
    ::close(out);
    ::unlink(tmp.c_str());
    return s;
  };
  if (absl::Status s = WriteAllAt(out, prefix, 0, tmp); !s.ok()) return fail(s);
  int64_t out_pos = static_cast<int64_t>(prefix.size());
  std::string chunk;
  for (int64_t pos = keep_from; pos < physical_end_;) {
    const size_t n = static_cast<size_t>(std::min<int64_t>(physical_end_ - pos, 1 << 20));
    if (absl::Status s = PReadAll(fd_, pos, n, &chunk, path_); !s.ok()) return fail(s);
    if (absl::Status s = WriteAllAt(out, chunk, out_pos, tmp); !s.ok()) return fail(s);
    pos += static_cast<int64_t>(n);
    out_pos += static_cast<int64_t>(n);
  }
  if (::fsync(out) != 0) return fail(Errno(errno, "cannot sync", tmp));
  ::close(out);
  if (::rename(tmp.c_str(), path_.c_str()) != 0) {
    const int err = errno;
    ::unlink(tmp.c_str());
    return Errno(err, "cannot rename over", path_);
  }
  // From here the new file is the log; a failure to reopen it leaves this intake unusable.
  absl::Status dir = SyncDir(path_);
  const int fd = ::open(path_.c_str(), O_RDWR | O_CLOEXEC);
  absl::Status reopened = fd < 0 ? Errno(errno, "cannot reopen", path_) : LockFile(fd, path_);
  if (!reopened.ok() || !dir.ok()) {
    broken_ = dir.ok() ? reopened : dir;
    if (fd >= 0) ::close(fd);
    return broken_;
  }
  ::close(fd_);
  fd_ = fd;
  const int64_t dropped = keep_from - kHeaderSize;
  physical_end_ = out_pos;
  {
    absl::MutexLock lock(&mu_);
    delta_ = new_base - kHeaderSize;
    min_consumed_ = c;
  }
  Log(absl::StrCat(path_, ": compacted up to offset ", c, " (", ids.ids_size(), " ids kept, file ",
                   dropped + kHeaderSize, " -> ", static_cast<int64_t>(prefix.size()),
                   " bytes before the kept records)"));
  return absl::OkStatus();
}

}  // namespace viper::learner
