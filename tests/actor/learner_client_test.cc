#include "actor/learner_client.h"

#include <unistd.h>

#include <filesystem>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "learner/service/episode_intake.h"
#include "learner/service/learner_server.h"
#include "learner/service/weight_publisher.h"
#include "tests/protocol/test_episodes.h"

namespace viper::actor {
namespace {

using protocol::testing::MakeEpisode;
using protocol::testing::MakeWeightSet;
using ::testing::HasSubstr;

RetryOptions FastRetry() {
  RetryOptions r;
  r.initial_backoff = absl::Milliseconds(20);
  r.max_backoff = absl::Milliseconds(200);
  r.jitter_seed = 7;
  return r;
}

auto Quiet() {
  return [](absl::string_view) {};
}

class LearnerClientTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = absl::StrCat(::testing::TempDir(), "/viper_learner_client_",
                        ::testing::UnitTest::GetInstance()->current_test_info()->name(), "_",
                        getpid());
    std::filesystem::remove_all(dir_);
    OpenIntake(0);
  }

  void OpenIntake(uint64_t consumed) {
    learner::EpisodeIntakeOptions options;
    options.log = Quiet();
    auto intake = learner::EpisodeIntake::Open(dir_, consumed, options);
    ASSERT_TRUE(intake.ok()) << intake.status();
    intake_ = std::move(*intake);
  }

  // port 0: a free one, remembered for restarts on the same port.
  void StartServer(int port = 0) {
    learner::LearnerServerOptions options;
    options.address = absl::StrCat("127.0.0.1:", port);
    options.auth_token = "tok";
    options.intake = intake_.get();
    options.publisher = &publisher_;
    options.shutdown_grace = absl::Seconds(1);
    auto server = learner::StartLearnerServer(options);
    ASSERT_TRUE(server.ok()) << server.status();
    server_ = std::move(*server);
    port_ = server_->port();
  }

  std::string Target() const { return absl::StrCat("127.0.0.1:", port_); }

  EpisodeOutboxOptions OutboxOptions() const {
    EpisodeOutboxOptions o;
    o.auth_token = "tok";
    o.max_batch_episodes = 4;
    o.call_deadline = absl::Seconds(2);
    o.retry = FastRetry();
    o.log = Quiet();
    return o;
  }

  WeightWatcherOptions WatcherOptions() const {
    WeightWatcherOptions o;
    o.auth_token = "tok";
    o.actor_id = "actor-1";
    o.retry = FastRetry();
    o.log = Quiet();
    return o;
  }

  std::string dir_;
  std::unique_ptr<learner::EpisodeIntake> intake_;
  learner::WeightPublisher publisher_;
  std::unique_ptr<learner::LearnerServer> server_;
  int port_ = 0;
};

TEST_F(LearnerClientTest, OutboxResendsAcrossLearnerRestartAndEachEpisodeCountsOnce) {
  StartServer();
  EpisodeOutbox outbox(CreateLearnerChannel(Target()), OutboxOptions());
  for (uint64_t s = 0; s < 10; ++s) ASSERT_TRUE(outbox.Push(MakeEpisode("a", 3, s)).ok());
  ASSERT_TRUE(outbox.Flush(absl::Seconds(10)).ok());

  // The learner trains on 6 of them and checkpoints, then dies.
  std::map<uint64_t, int> trained;
  for (const protocol::Episode& e : intake_->Take(6)) ++trained[e.id.seq];
  const uint64_t checkpoint = intake_->consumed_offset();
  server_->Shutdown();
  server_.reset();
  intake_.reset();

  // The actor carries on while the learner is down.
  for (uint64_t s = 10; s < 25; ++s) ASSERT_TRUE(outbox.Push(MakeEpisode("a", 3, s)).ok());
  absl::SleepFor(absl::Milliseconds(300));
  EXPECT_GT(outbox.counters().retries, 0u);
  EXPECT_EQ(outbox.queued(), 15u);

  // The learner comes back on the same port from its checkpoint.
  OpenIntake(checkpoint);
  StartServer(port_);
  ASSERT_TRUE(outbox.Flush(absl::Seconds(10)).ok()) << outbox.queued();
  for (const protocol::Episode& e : intake_->TakeAll()) ++trained[e.id.seq];
  ASSERT_EQ(trained.size(), 25u);
  for (const auto& [seq, n] : trained) EXPECT_EQ(n, 1) << "seq " << seq;

  const OutboxCounters c = outbox.counters();
  EXPECT_EQ(c.pushed, 25u);
  EXPECT_EQ(c.acked, 25u);
  EXPECT_EQ(c.rejected, 0u);
  EXPECT_EQ(outbox.queued(), 0u);
}

TEST_F(LearnerClientTest, RejectedEpisodeIsDroppedAndCounted) {
  StartServer();
  std::vector<std::string> lines;
  EpisodeOutboxOptions options = OutboxOptions();
  absl::Mutex mu;
  options.log = [&](absl::string_view line) {
    absl::MutexLock lock(&mu);
    lines.emplace_back(line);
  };
  protocol::Episode bad = MakeEpisode("a", 1, 1);
  bad.steps.back().done = false;
  {
    EpisodeOutbox checking(CreateLearnerChannel(Target()), OutboxOptions());
    const absl::Status s = checking.Push(bad);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
    EXPECT_THAT(std::string(s.message()), HasSubstr("steps[2].done is false on the last step"));
    EXPECT_EQ(checking.queued(), 0u);
  }
  // Without the check at Push the learner's REJECTED ack drops it.
  options.validate_on_push = false;
  EpisodeOutbox outbox(CreateLearnerChannel(Target()), options);
  ASSERT_TRUE(outbox.Push(MakeEpisode("a", 1, 0)).ok());
  ASSERT_TRUE(outbox.Push(bad).ok());
  ASSERT_TRUE(outbox.Flush(absl::Seconds(10)).ok());
  EXPECT_EQ(outbox.counters().acked, 1u);
  EXPECT_EQ(outbox.counters().rejected, 1u);
  EXPECT_EQ(intake_->pending(), 1u);
  absl::MutexLock lock(&mu);
  ASSERT_FALSE(lines.empty());
  EXPECT_THAT(lines.back(), HasSubstr("steps[2].done is false on the last step"));
}

// The learner stored an earlier attempt but its reply was lost: the resend is a DUPLICATE, which
// the outbox counts as acknowledged.
TEST_F(LearnerClientTest, DuplicateCountsAsAcknowledged) {
  StartServer();
  ASSERT_TRUE(intake_->Accept({MakeEpisode("a", 1, 0)}).ok());
  EpisodeOutbox outbox(CreateLearnerChannel(Target()), OutboxOptions());
  ASSERT_TRUE(outbox.Push(MakeEpisode("a", 1, 0)).ok());
  ASSERT_TRUE(outbox.Push(MakeEpisode("a", 1, 1)).ok());
  ASSERT_TRUE(outbox.Flush(absl::Seconds(10)).ok());
  EXPECT_EQ(outbox.counters().acked, 2u);
  EXPECT_EQ(outbox.counters().duplicates, 1u);
  EXPECT_EQ(intake_->pending(), 2u);
}

TEST_F(LearnerClientTest, WrongTokenKeepsEpisodesQueued) {
  StartServer();
  EpisodeOutboxOptions options = OutboxOptions();
  options.auth_token = "nope";
  EpisodeOutbox outbox(CreateLearnerChannel(Target()), options);
  ASSERT_TRUE(outbox.Push(MakeEpisode("a", 1, 0)).ok());
  EXPECT_EQ(outbox.Flush(absl::Milliseconds(300)).code(), absl::StatusCode::kDeadlineExceeded);
  EXPECT_EQ(outbox.queued(), 1u);
  EXPECT_EQ(intake_->pending(), 0u);
  EXPECT_GT(outbox.counters().retries, 0u);
}

TEST_F(LearnerClientTest, OutboxIsBounded) {
  StartServer();
  const int dead_port = port_;
  server_->Shutdown();  // nobody listens there now
  EpisodeOutboxOptions options = OutboxOptions();
  options.max_episodes = 3;
  EpisodeOutbox outbox(CreateLearnerChannel(absl::StrCat("127.0.0.1:", dead_port)), options);
  for (uint64_t s = 0; s < 3; ++s) ASSERT_TRUE(outbox.Push(MakeEpisode("a", 1, s)).ok());
  absl::Status full = outbox.Push(MakeEpisode("a", 1, 3));
  EXPECT_EQ(full.code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(std::string(full.message()), HasSubstr("3 unacknowledged"));
  const absl::Time start = absl::Now();
  EXPECT_EQ(outbox.Push(MakeEpisode("a", 1, 3), absl::Milliseconds(200)).code(),
            absl::StatusCode::kResourceExhausted);
  EXPECT_GE(absl::Now() - start, absl::Milliseconds(190));
  EXPECT_EQ(outbox.Flush(absl::Milliseconds(100)).code(), absl::StatusCode::kDeadlineExceeded);
  EXPECT_EQ(outbox.queued(), 3u);
  EXPECT_EQ(outbox.counters().pushed, 3u);

  // A Push waiting for room gets it once the learner is back and acknowledges.
  server_.reset();
  StartServer(dead_port);
  ASSERT_TRUE(outbox.Push(MakeEpisode("a", 1, 3), absl::Seconds(10)).ok());
  ASSERT_TRUE(outbox.Flush(absl::Seconds(10)).ok());
  EXPECT_EQ(intake_->pending(), 4u);
  outbox.Stop();
  EXPECT_EQ(outbox.Push(MakeEpisode("a", 1, 4)).code(), absl::StatusCode::kFailedPrecondition);
}

TEST_F(LearnerClientTest, WatcherGetsVersionsAndReconnectsAfterLearnerRestart) {
  const protocol::WeightSet v1 = MakeWeightSet(1, 3 << 20);
  ASSERT_TRUE(publisher_.Publish(v1).ok());
  StartServer();
  WeightWatcher watcher(CreateLearnerChannel(Target()), WatcherOptions());
  auto got = watcher.WaitForVersion(1, absl::Seconds(10));
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_EQ((*got)->version, 1);
  EXPECT_TRUE((*got)->tensors[0].bytes == v1.tensors[0].bytes);
  EXPECT_EQ(watcher.Latest(), *got);

  ASSERT_TRUE(publisher_.Publish(MakeWeightSet(2)).ok());
  got = watcher.WaitForVersion(2, absl::Seconds(10));
  ASSERT_TRUE(got.ok()) << got.status();

  // The learner goes away; version 3 is published while it is down and seen after it is back.
  server_->Shutdown();
  server_.reset();
  ASSERT_TRUE(publisher_.Publish(MakeWeightSet(3)).ok());
  EXPECT_EQ(watcher.WaitForVersion(3, absl::Milliseconds(200)).status().code(),
            absl::StatusCode::kDeadlineExceeded);
  StartServer(port_);
  got = watcher.WaitForVersion(3, absl::Seconds(10));
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_TRUE((*got)->tensors[0].bytes == MakeWeightSet(3).tensors[0].bytes);
  const WatcherCounters c = watcher.counters();
  EXPECT_EQ(c.versions, 3u);
  EXPECT_GE(c.stream_errors, 1u);
  EXPECT_GE(c.streams, 2u);
  EXPECT_EQ(watcher.latest_version(), 3);

  const absl::Time start = absl::Now();
  watcher.Stop();
  EXPECT_LT(absl::Now() - start, absl::Seconds(2));
  EXPECT_EQ(watcher.WaitForVersion(4, absl::Seconds(5)).status().code(),
            absl::StatusCode::kCancelled);
}

TEST_F(LearnerClientTest, WatcherStartingWithAVersionSkipsIt) {
  ASSERT_TRUE(publisher_.Publish(MakeWeightSet(5)).ok());
  StartServer();
  WeightWatcherOptions options = WatcherOptions();
  options.have_version = 5;
  WeightWatcher watcher(CreateLearnerChannel(Target()), options);
  EXPECT_EQ(watcher.WaitForVersion(5, absl::Milliseconds(300)).status().code(),
            absl::StatusCode::kDeadlineExceeded);  // it has 5 but no set from the stream yet
  EXPECT_EQ(watcher.Latest(), nullptr);
  ASSERT_TRUE(publisher_.Publish(MakeWeightSet(6)).ok());
  auto got = watcher.WaitForVersion(6, absl::Seconds(10));
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_EQ(watcher.counters().versions, 1u);
}

}  // namespace
}  // namespace viper::actor
