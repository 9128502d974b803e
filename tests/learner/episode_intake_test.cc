#include "learner/service/episode_intake.h"

#include <fcntl.h>
#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <functional>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "common/metrics/metrics.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "tests/protocol/test_episodes.h"

namespace viper::learner {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using protocol::testing::MakeEpisode;

std::string FreshDir(absl::string_view name) {
  const std::string dir = absl::StrCat(::testing::TempDir(), "/viper_intake_", name, "_", getpid());
  std::filesystem::remove_all(dir);
  return dir;
}

std::string ReadAll(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

void WriteAll(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

std::vector<uint64_t> Seqs(const std::vector<protocol::Episode>& episodes) {
  std::vector<uint64_t> out;
  for (const protocol::Episode& e : episodes) out.push_back(e.id.seq);
  return out;
}

std::vector<AckStatus> Statuses(const std::vector<EpisodeAck>& acks) {
  std::vector<AckStatus> out;
  for (const EpisodeAck& a : acks) out.push_back(a.status);
  return out;
}

// Collects the intake's log lines.
struct LogSink {
  absl::Mutex mu;
  std::vector<std::string> lines;
  EpisodeIntakeOptions Options() {
    EpisodeIntakeOptions o;
    o.log = [this](absl::string_view line) {
      absl::MutexLock lock(&mu);
      lines.emplace_back(line);
    };
    return o;
  }
  std::string All() {
    absl::MutexLock lock(&mu);
    std::string out;
    for (const std::string& l : lines) absl::StrAppend(&out, l, "\n");
    return out;
  }
};

std::unique_ptr<EpisodeIntake> OpenOrDie(const std::string& dir, uint64_t offset,
                                         EpisodeIntakeOptions options = {}) {
  auto intake = EpisodeIntake::Open(dir, offset, std::move(options));
  EXPECT_TRUE(intake.ok()) << intake.status();
  return intake.ok() ? std::move(*intake) : nullptr;
}

TEST(EpisodeIntakeTest, AcceptsAndHandsOutInOrder) {
  const std::string dir = FreshDir("order");
  auto intake = OpenOrDie(dir, 0);
  ASSERT_NE(intake, nullptr);
  EXPECT_EQ(intake->consumed_offset(), 0u);
  auto acks = intake->Accept({MakeEpisode("a", 1, 0), MakeEpisode("a", 1, 1)});
  ASSERT_TRUE(acks.ok()) << acks.status();
  EXPECT_THAT(Statuses(*acks), ElementsAre(AckStatus::kAccepted, AckStatus::kAccepted));
  ASSERT_TRUE(intake->Accept({MakeEpisode("b", 1, 2)}).ok());
  EXPECT_EQ(intake->pending(), 3u);
  EXPECT_THAT(Seqs(intake->Take(2)), ElementsAre(0, 1));
  EXPECT_LT(intake->consumed_offset(), intake->end_offset());
  EXPECT_THAT(Seqs(intake->TakeAll()), ElementsAre(2));
  EXPECT_EQ(intake->consumed_offset(), intake->end_offset());
  EXPECT_TRUE(intake->TakeAll().empty());
  EXPECT_TRUE(std::filesystem::exists(dir + "/episodes.wal"));
}

TEST(EpisodeIntakeTest, DeduplicatesWithinAndAcrossCalls) {
  auto intake = OpenOrDie(FreshDir("dedup"), 0);
  ASSERT_NE(intake, nullptr);
  ASSERT_TRUE(intake->Accept({MakeEpisode("a", 1, 0)}).ok());
  auto acks = intake->Accept({MakeEpisode("a", 1, 0), MakeEpisode("a", 1, 1),
                              MakeEpisode("a", 1, 1), MakeEpisode("a", 2, 0)});
  ASSERT_TRUE(acks.ok());
  EXPECT_THAT(Statuses(*acks), ElementsAre(AckStatus::kDuplicate, AckStatus::kAccepted,
                                           AckStatus::kDuplicate, AckStatus::kAccepted));
  // A duplicate of an episode already handed out is still a duplicate.
  intake->TakeAll();
  acks = intake->Accept({MakeEpisode("a", 1, 1)});
  ASSERT_TRUE(acks.ok());
  EXPECT_THAT(Statuses(*acks), ElementsAre(AckStatus::kDuplicate));
  EXPECT_EQ(intake->pending(), 0u);
  const IntakeCounters c = intake->counters();
  EXPECT_EQ(c.accepted, 3u);
  EXPECT_EQ(c.duplicates, 3u);
  EXPECT_EQ(c.taken, 3u);
}

TEST(EpisodeIntakeTest, RejectsMalformedWithReasonAndStoresNothingOfIt) {
  auto intake = OpenOrDie(FreshDir("reject"), 0);
  ASSERT_NE(intake, nullptr);
  protocol::Episode bad = MakeEpisode("a", 1, 1);
  bad.steps[1].chosen = 7;
  auto acks = intake->Accept({MakeEpisode("a", 1, 0), bad});
  ASSERT_TRUE(acks.ok());
  EXPECT_THAT(Statuses(*acks), ElementsAre(AckStatus::kAccepted, AckStatus::kRejected));
  EXPECT_THAT((*acks)[1].reason, HasSubstr("steps[1].chosen 7 is out of range"));
  EXPECT_EQ((*acks)[1].id, bad.id);
  // The fixed episode with the same id is not a duplicate: the bad one was never stored.
  acks = intake->Accept({MakeEpisode("a", 1, 1)});
  ASSERT_TRUE(acks.ok());
  EXPECT_THAT(Statuses(*acks), ElementsAre(AckStatus::kAccepted));
  EXPECT_EQ(intake->counters().rejected, 1u);
}

// An authenticated actor still cannot make up a task type: it would become a metrics label.
TEST(EpisodeIntakeTest, RejectsATaskTypeTheEnvironmentDoesNotHave) {
  auto intake = OpenOrDie(FreshDir("task_type"), 0);
  ASSERT_NE(intake, nullptr);
  protocol::Episode made_up = MakeEpisode("a", 1, 0);
  made_up.task_type = "label_number_123456";
  auto acks = intake->Accept({made_up, MakeEpisode("a", 1, 1)});
  ASSERT_TRUE(acks.ok());
  EXPECT_THAT(Statuses(*acks), ElementsAre(AckStatus::kRejected, AckStatus::kAccepted));
  EXPECT_THAT((*acks)[0].reason,
              HasSubstr("task_type 'label_number_123456' is not one of the environment's task types"));
}

TEST(EpisodeIntakeTest, ReplayAfterRestartHandsOutExactlyTheUnconsumedOnce) {
  const std::string dir = FreshDir("replay");
  uint64_t checkpoint = 0;
  {
    auto intake = OpenOrDie(dir, 0);
    ASSERT_NE(intake, nullptr);
    ASSERT_TRUE(intake->Accept({MakeEpisode("a", 1, 0), MakeEpisode("a", 1, 1)}).ok());
    ASSERT_TRUE(intake->Accept({MakeEpisode("a", 1, 2), MakeEpisode("b", 5, 3)}).ok());
    ASSERT_TRUE(intake->Accept({MakeEpisode("b", 5, 4)}).ok());
    EXPECT_THAT(Seqs(intake->Take(2)), ElementsAre(0, 1));
    checkpoint = intake->consumed_offset();  // the update using 0 and 1 was checkpointed
    EXPECT_THAT(Seqs(intake->Take(1)), ElementsAre(2));  // this update is lost in the crash
  }
  {
    auto intake = OpenOrDie(dir, checkpoint);
    ASSERT_NE(intake, nullptr);
    EXPECT_EQ(intake->pending(), 3u);
    EXPECT_EQ(intake->counters().replayed_consumed, 2u);
    EXPECT_EQ(intake->counters().replayed_pending, 3u);
    // Actors resend everything (their acks were lost too): all duplicates.
    auto acks =
        intake->Accept({MakeEpisode("a", 1, 0), MakeEpisode("a", 1, 1), MakeEpisode("a", 1, 2),
                        MakeEpisode("b", 5, 3), MakeEpisode("b", 5, 4)});
    ASSERT_TRUE(acks.ok());
    for (const EpisodeAck& a : *acks) EXPECT_EQ(a.status, AckStatus::kDuplicate);
    const std::vector<protocol::Episode> taken = intake->TakeAll();
    EXPECT_THAT(Seqs(taken), ElementsAre(2, 3, 4));
    EXPECT_EQ(taken[1].id.actor_id, "b");
    EXPECT_EQ(taken[1].steps.size(), 3u);
    checkpoint = intake->consumed_offset();
    ASSERT_TRUE(intake->Accept({MakeEpisode("c", 1, 5)}).ok());
  }
  {
    auto intake = OpenOrDie(dir, checkpoint);
    ASSERT_NE(intake, nullptr);
    EXPECT_THAT(Seqs(intake->TakeAll()), ElementsAre(5));
  }
  {
    // Offset 0 (no checkpoint yet): everything is pending again.
    auto intake = OpenOrDie(dir, 0);
    ASSERT_NE(intake, nullptr);
    EXPECT_THAT(Seqs(intake->TakeAll()), ElementsAre(0, 1, 2, 3, 4, 5));
  }
}

TEST(EpisodeIntakeTest, OffsetThatIsNoRecordBoundaryIsRefused) {
  const std::string dir = FreshDir("offset");
  uint64_t end = 0;
  {
    auto intake = OpenOrDie(dir, 0);
    ASSERT_NE(intake, nullptr);
    ASSERT_TRUE(intake->Accept({MakeEpisode("a", 1, 0), MakeEpisode("a", 1, 1)}).ok());
    end = intake->end_offset();
  }
  auto inside = EpisodeIntake::Open(dir, 7);
  EXPECT_EQ(inside.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(inside.status().message()), HasSubstr("falls inside the record"));
  auto beyond = EpisodeIntake::Open(dir, end + 100);
  EXPECT_EQ(beyond.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(beyond.status().message()), HasSubstr("beyond the end of the log"));
  EXPECT_TRUE(EpisodeIntake::Open(dir, end).ok());
}

// A crash mid-append leaves part of a record; it was never acknowledged and is dropped.
TEST(EpisodeIntakeTest, TornTailIsTruncatedAndLogged) {
  const std::string dir = FreshDir("torn");
  const std::string wal = dir + "/episodes.wal";
  uint64_t end_before_last = 0;
  {
    auto intake = OpenOrDie(dir, 0);
    ASSERT_NE(intake, nullptr);
    ASSERT_TRUE(intake->Accept({MakeEpisode("a", 1, 0)}).ok());
    ASSERT_TRUE(intake->Accept({MakeEpisode("a", 1, 1)}).ok());
    end_before_last = intake->end_offset();
    ASSERT_TRUE(intake->Accept({MakeEpisode("a", 1, 2)}).ok());
  }
  const std::string full = ReadAll(wal);

  struct Damage {
    const char* name;
    std::function<std::string(const std::string&)> apply;
    size_t pending;  // after reopening
  };
  const std::vector<Damage> damages = {
      {"cut mid-payload", [](const std::string& f) { return f.substr(0, f.size() - 10); }, 2},
      {"zeros after the end", [](const std::string& f) { return f + std::string(4096, '\0'); }, 3},
      {"last payload flipped",
       [](const std::string& f) {
         std::string g = f;
         g[g.size() - 3] ^= 0x40;
         return g;
       },
       2},
  };
  for (const Damage& d : damages) {
    SCOPED_TRACE(d.name);
    WriteAll(wal, d.apply(full));
    LogSink sink;
    auto intake = OpenOrDie(dir, 0, sink.Options());
    ASSERT_NE(intake, nullptr);
    const size_t expected_pending = d.pending;
    EXPECT_EQ(intake->pending(), expected_pending);
    if (expected_pending == 2u) {
      EXPECT_EQ(intake->end_offset(), end_before_last);
      EXPECT_THAT(sink.All(), HasSubstr("dropping a torn record"));
    }
    EXPECT_GT(intake->counters().truncated_bytes, 0u);
    // The log takes appends again right where the valid part ended, and replays cleanly.
    ASSERT_TRUE(intake->Accept({MakeEpisode("a", 1, 9)}).ok());
    intake.reset();
    auto again = OpenOrDie(dir, 0);
    ASSERT_NE(again, nullptr);
    EXPECT_EQ(again->counters().truncated_bytes, 0u);
    EXPECT_EQ(again->pending(), expected_pending + 1);
  }
}

TEST(EpisodeIntakeTest, TornRecordHeaderIsTruncated) {
  const std::string dir = FreshDir("tornheader");
  const std::string wal = dir + "/episodes.wal";
  uint64_t end_before_last = 0;
  {
    auto intake = OpenOrDie(dir, 0);
    ASSERT_NE(intake, nullptr);
    ASSERT_TRUE(intake->Accept({MakeEpisode("a", 1, 0)}).ok());
    end_before_last = intake->end_offset();
    ASSERT_TRUE(intake->Accept({MakeEpisode("a", 1, 1)}).ok());
  }
  std::string f = ReadAll(wal);
  // Logical offsets count from the end of the file header; the log was never compacted.
  auto fresh = OpenOrDie(dir, 0);
  ASSERT_NE(fresh, nullptr);
  const size_t file_header = f.size() - fresh->end_offset();
  fresh.reset();
  WriteAll(wal, f.substr(0, file_header + end_before_last + 5));
  LogSink sink;
  auto intake = OpenOrDie(dir, 0, sink.Options());
  ASSERT_NE(intake, nullptr);
  EXPECT_EQ(intake->pending(), 1u);
  EXPECT_EQ(intake->counters().truncated_bytes, 5u);
  EXPECT_THAT(sink.All(), HasSubstr("dropping a torn record"));
}

TEST(EpisodeIntakeTest, CorruptRecordInTheMiddleIsReported) {
  const std::string dir = FreshDir("corrupt");
  const std::string wal = dir + "/episodes.wal";
  uint64_t end_first = 0;
  {
    auto intake = OpenOrDie(dir, 0);
    ASSERT_NE(intake, nullptr);
    ASSERT_TRUE(intake->Accept({MakeEpisode("a", 1, 0)}).ok());
    end_first = intake->end_offset();
    ASSERT_TRUE(intake->Accept({MakeEpisode("a", 1, 1)}).ok());
    ASSERT_TRUE(intake->Accept({MakeEpisode("a", 1, 2)}).ok());
  }
  const std::string good = ReadAll(wal);
  size_t file_header = 0;
  {
    auto intake = OpenOrDie(dir, 0);
    ASSERT_NE(intake, nullptr);
    file_header = good.size() - intake->end_offset();
  }
  // A flipped bit in the second record's payload.
  std::string bad = good;
  bad[file_header + end_first + 12 + 20] ^= 0x01;
  WriteAll(wal, bad);
  auto refused = EpisodeIntake::Open(dir, 0);
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_THAT(std::string(refused.status().message()),
              HasSubstr(absl::StrCat("record at offset ", end_first)));
  EXPECT_THAT(std::string(refused.status().message()), HasSubstr("fails its checksum"));
  EXPECT_EQ(ReadAll(wal), bad);  // nothing was dropped

  EpisodeIntakeOptions skip;
  skip.skip_corrupt_records = true;
  skip.log = [](absl::string_view) {};
  auto skipping = OpenOrDie(dir, 0, skip);
  ASSERT_NE(skipping, nullptr);
  EXPECT_EQ(skipping->counters().corrupt_records_skipped, 1u);
  EXPECT_THAT(Seqs(skipping->TakeAll()), ElementsAre(0, 2));
  skipping.reset();

  // A damaged length field cannot be skipped (where would the next record start?).
  bad = good;
  bad[file_header + end_first + 1] ^= 0x10;
  WriteAll(wal, bad);
  auto length = EpisodeIntake::Open(dir, 0, skip);
  EXPECT_EQ(length.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_THAT(std::string(length.status().message()), HasSubstr("corrupt length"));

  // So is a file that is no episode log at all.
  WriteAll(wal, "this is not a log, but it is long enough to hold a header");
  auto garbage = EpisodeIntake::Open(dir, 0);
  EXPECT_EQ(garbage.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_THAT(std::string(garbage.status().message()), HasSubstr("header"));
}

TEST(EpisodeIntakeTest, CompactionKeepsOffsetsAndDedup) {
  const std::string dir = FreshDir("compact");
  const std::string wal = dir + "/episodes.wal";
  uint64_t checkpoint = 0;
  uint64_t consumed = 0;
  size_t size_before = 0;
  {
    EpisodeIntakeOptions quiet;
    quiet.log = [](absl::string_view) {};
    auto intake = OpenOrDie(dir, 0, quiet);
    ASSERT_NE(intake, nullptr);
    std::vector<protocol::Episode> batch;
    for (uint64_t s = 0; s < 10; ++s) batch.push_back(MakeEpisode("a", 1, s, 20));
    ASSERT_TRUE(intake->Accept(std::move(batch)).ok());
    intake->Take(6);
    checkpoint = intake->consumed_offset();
    intake->Take(2);  // taken, not yet checkpointed
    consumed = intake->consumed_offset();
    size_before = ReadAll(wal).size();
    EXPECT_EQ(intake->Compact(consumed + 1).code(), absl::StatusCode::kFailedPrecondition);
    ASSERT_TRUE(intake->Compact(checkpoint).ok());
    EXPECT_LT(ReadAll(wal).size(), size_before);
    EXPECT_EQ(intake->consumed_offset(), consumed);
    // Still the same log for appends, dedup and hand-out.
    auto acks = intake->Accept({MakeEpisode("a", 1, 0), MakeEpisode("a", 1, 10)});
    ASSERT_TRUE(acks.ok());
    EXPECT_THAT(Statuses(*acks), ElementsAre(AckStatus::kDuplicate, AckStatus::kAccepted));
    EXPECT_THAT(Seqs(intake->TakeAll()), ElementsAre(8, 9, 10));
  }
  // Restart from the checkpoint taken before compaction: 6 and 7 come back, ids are remembered.
  auto intake = OpenOrDie(dir, checkpoint);
  ASSERT_NE(intake, nullptr);
  EXPECT_THAT(Seqs(intake->TakeAll()), ElementsAre(6, 7, 8, 9, 10));
  auto acks = intake->Accept({MakeEpisode("a", 1, 3)});
  ASSERT_TRUE(acks.ok());
  EXPECT_THAT(Statuses(*acks), ElementsAre(AckStatus::kDuplicate));
  intake.reset();
  // A checkpoint older than the compaction point cannot be honoured any more.
  auto old = EpisodeIntake::Open(dir, 0);
  EXPECT_EQ(old.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(old.status().message()), HasSubstr("compaction point"));
}

TEST(EpisodeIntakeTest, SecondIntakeOnTheSameLogIsRefused) {
  const std::string dir = FreshDir("lock");
  auto first = OpenOrDie(dir, 0);
  ASSERT_NE(first, nullptr);
  auto second = EpisodeIntake::Open(dir, 0);
  EXPECT_EQ(second.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(second.status().message()), HasSubstr("in use by another"));
  first.reset();
  EXPECT_TRUE(EpisodeIntake::Open(dir, 0).ok());
}

TEST(EpisodeIntakeTest, ConcurrentResendsStoreEachEpisodeOnce) {
  auto intake = OpenOrDie(FreshDir("concurrent"), 0);
  ASSERT_NE(intake, nullptr);
  std::atomic<int> accepted{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&] {
      for (uint64_t s = 0; s < 50; s += 5) {
        std::vector<protocol::Episode> batch;
        for (uint64_t k = s; k < s + 5; ++k) batch.push_back(MakeEpisode("a", 1, k, 1));
        auto acks = intake->Accept(std::move(batch));
        ASSERT_TRUE(acks.ok());
        for (const EpisodeAck& a : *acks) accepted += a.status == AckStatus::kAccepted;
      }
    });
  }
  for (std::thread& t : threads) t.join();
  EXPECT_EQ(accepted.load(), 50);
  EXPECT_EQ(intake->pending(), 50u);
  EXPECT_EQ(intake->counters().duplicates, 150u);
}

TEST(EpisodeIntakeTest, CountsIntoMetricsRegistry) {
  MetricsRegistry registry;
  EpisodeIntakeOptions options;
  options.metrics = &registry;
  auto intake = OpenOrDie(FreshDir("metrics"), 0, options);
  ASSERT_NE(intake, nullptr);
  protocol::Episode bad = MakeEpisode("a", 1, 2);
  bad.task_type.clear();
  ASSERT_TRUE(intake->Accept({MakeEpisode("a", 1, 0), MakeEpisode("a", 1, 0), bad}).ok());
  const std::string text = registry.Expose();
  EXPECT_THAT(text, HasSubstr("viper_learner_episodes_received_total{result=\"accepted\"} 1"));
  EXPECT_THAT(text, HasSubstr("viper_learner_episodes_received_total{result=\"duplicate\"} 1"));
  EXPECT_THAT(text, HasSubstr("viper_learner_episodes_received_total{result=\"rejected\"} 1"));
  EXPECT_THAT(text, HasSubstr("viper_learner_episodes_pending 1"));
}

}  // namespace
}  // namespace viper::learner
