#include "learner/service/learner_server.h"

#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <limits>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/notification.h"
#include "absl/time/clock.h"
#include "common/grpc/grpc_auth.h"
#include "gmock/gmock.h"
#include "grpcpp/create_channel.h"
#include "grpcpp/security/credentials.h"
#include "gtest/gtest.h"
#include "protocol/episode_codec.h"
#include "tests/protocol/test_episodes.h"

namespace viper::learner {
namespace {

using ::testing::HasSubstr;
using protocol::testing::MakeEpisode;
using protocol::testing::MakeWeightSet;

class LearnerServerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = absl::StrCat(::testing::TempDir(), "/viper_learner_server_",
                        ::testing::UnitTest::GetInstance()->current_test_info()->name(), "_",
                        getpid());
    std::filesystem::remove_all(dir_);
    auto intake = EpisodeIntake::Open(dir_, 0);
    ASSERT_TRUE(intake.ok()) << intake.status();
    intake_ = std::move(*intake);
  }

  void StartServer(LearnerServerOptions options = {}) {
    options.intake = intake_.get();
    options.publisher = &publisher_;
    options.shutdown_grace = absl::Seconds(2);
    auto server = StartLearnerServer(options);
    ASSERT_TRUE(server.ok()) << server.status();
    server_ = std::move(*server);
    channel_ = grpc::CreateChannel(absl::StrCat("127.0.0.1:", server_->port()),
                                   grpc::InsecureChannelCredentials());
    stub_ = learner::v1::LearnerService::NewStub(channel_);
  }

  grpc::Status Submit(const std::vector<protocol::Episode>& episodes, v1::SubmitResponse* response,
                      const std::string& token = "") {
    v1::SubmitRequest request;
    request.set_protocol_version(1);
    for (const protocol::Episode& e : episodes) protocol::ToProto(e, request.add_episodes());
    grpc::ClientContext context;
    context.set_deadline(absl::ToChronoTime(absl::Now() + absl::Seconds(5)));
    AttachBearerToken(&context, token);
    return stub_->SubmitEpisodes(&context, request, response);
  }

  std::string dir_;
  std::unique_ptr<EpisodeIntake> intake_;
  WeightPublisher publisher_;
  std::unique_ptr<LearnerServer> server_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<learner::v1::LearnerService::Stub> stub_;
};

// Reads one complete version from an open stream.
absl::StatusOr<protocol::WeightSet> ReadVersion(grpc::ClientReader<v1::WeightsChunk>* reader,
                                      std::vector<size_t>* chunk_sizes = nullptr) {
  protocol::WeightSetAssembler assembler;
  v1::WeightsChunk chunk;
  while (reader->Read(&chunk)) {
    if (chunk_sizes != nullptr) chunk_sizes->push_back(chunk.data().size());
    auto done = assembler.Add(std::move(chunk));
    if (!done.ok()) return done.status();
    if (done->has_value()) return std::move(**done);
    chunk.Clear();
  }
  return absl::UnavailableError("stream ended");
}

struct Watch {
  grpc::ClientContext context;
  std::unique_ptr<grpc::ClientReader<v1::WeightsChunk>> reader;
};

std::unique_ptr<Watch> OpenWatch(learner::v1::LearnerService::Stub* stub, int64_t have,
                                 const std::string& token = "") {
  auto w = std::make_unique<Watch>();
  AttachBearerToken(&w->context, token);
  v1::WatchRequest request;
  request.set_protocol_version(1);
  request.set_have_version(have);
  request.set_actor_id("actor-1");
  w->reader = stub->WatchWeights(&w->context, request);
  return w;
}

TEST_F(LearnerServerTest, SubmitIsAcknowledgedAndPending) {
  StartServer();
  v1::SubmitResponse response;
  ASSERT_TRUE(Submit({MakeEpisode("a", 1, 0), MakeEpisode("a", 1, 1)}, &response).ok());
  ASSERT_EQ(response.acks_size(), 2);
  EXPECT_EQ(response.acks(0).status(), v1::Ack::ACCEPTED);
  EXPECT_EQ(response.acks(1).id().seq(), 1u);
  EXPECT_EQ(response.acks(1).id().actor_id(), "a");
  EXPECT_EQ(intake_->pending(), 2u);
  const std::vector<protocol::Episode> taken = intake_->TakeAll();
  ASSERT_EQ(taken.size(), 2u);
  EXPECT_EQ(taken[0].steps[2].candidates[1], "take apple 1 from countertop 1");
}

TEST_F(LearnerServerTest, DuplicateResendIsAcknowledgedButNotPendingTwice) {
  StartServer();
  v1::SubmitResponse first, second;
  ASSERT_TRUE(Submit({MakeEpisode("a", 1, 0)}, &first).ok());
  ASSERT_TRUE(Submit({MakeEpisode("a", 1, 0), MakeEpisode("a", 1, 1)}, &second).ok());
  ASSERT_EQ(second.acks_size(), 2);
  EXPECT_EQ(second.acks(0).status(), v1::Ack::DUPLICATE);
  EXPECT_EQ(second.acks(1).status(), v1::Ack::ACCEPTED);
  EXPECT_EQ(intake_->pending(), 2u);
}

TEST_F(LearnerServerTest, MalformedEpisodeIsRejectedAndTheRestOfTheBatchAccepted) {
  StartServer();
  protocol::Episode bad = MakeEpisode("a", 1, 1);
  bad.steps[2].behaviour_logp = std::numeric_limits<float>::quiet_NaN();
  v1::SubmitResponse response;
  ASSERT_TRUE(Submit({MakeEpisode("a", 1, 0), bad, MakeEpisode("a", 1, 2)}, &response).ok());
  ASSERT_EQ(response.acks_size(), 3);
  EXPECT_EQ(response.acks(0).status(), v1::Ack::ACCEPTED);
  EXPECT_EQ(response.acks(1).status(), v1::Ack::REJECTED);
  EXPECT_THAT(response.acks(1).reason(), HasSubstr("steps[2].behaviour_logp is not finite"));
  EXPECT_EQ(response.acks(2).status(), v1::Ack::ACCEPTED);
  EXPECT_EQ(intake_->pending(), 2u);
}

TEST_F(LearnerServerTest, BadRequestsAreInvalidArgumentAndTheServerKeepsServing) {
  LearnerServerOptions options;
  options.max_episodes_per_request = 2;
  StartServer(options);
  v1::SubmitRequest request;
  request.set_protocol_version(2);
  v1::SubmitResponse response;
  {
    grpc::ClientContext context;
    const grpc::Status s = stub_->SubmitEpisodes(&context, request, &response);
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_THAT(s.error_message(), HasSubstr("protocol_version must be 1, got 2"));
  }
  const grpc::Status s =
      Submit({MakeEpisode("a", 1, 0), MakeEpisode("a", 1, 1), MakeEpisode("a", 1, 2)}, &response);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(s.error_message(), HasSubstr("episodes has 3 entries (max 2)"));
  EXPECT_EQ(intake_->pending(), 0u);
  {
    grpc::ClientContext context;
    v1::WatchRequest watch;
    watch.set_protocol_version(1);
    watch.set_actor_id("has space");
    auto reader = stub_->WatchWeights(&context, watch);
    v1::WeightsChunk chunk;
    EXPECT_FALSE(reader->Read(&chunk));
    const grpc::Status ws = reader->Finish();
    EXPECT_EQ(ws.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_THAT(ws.error_message(), HasSubstr("actor_id has character 0x20"));
  }
  ASSERT_TRUE(Submit({MakeEpisode("a", 1, 0)}, &response).ok());
  EXPECT_EQ(response.acks(0).status(), v1::Ack::ACCEPTED);
}

TEST_F(LearnerServerTest, CallsWithoutTheTokenAreUnauthenticated) {
  LearnerServerOptions options;
  options.auth_token = "s3cret";
  StartServer(options);
  v1::SubmitResponse response;
  EXPECT_EQ(Submit({MakeEpisode("a", 1, 0)}, &response).error_code(),
            grpc::StatusCode::UNAUTHENTICATED);
  EXPECT_EQ(Submit({MakeEpisode("a", 1, 0)}, &response, "wrong").error_code(),
            grpc::StatusCode::UNAUTHENTICATED);
  EXPECT_EQ(intake_->pending(), 0u);
  ASSERT_TRUE(Submit({MakeEpisode("a", 1, 0)}, &response, "s3cret").ok());
  EXPECT_EQ(intake_->pending(), 1u);

  ASSERT_TRUE(publisher_.Publish(MakeWeightSet(1)).ok());
  auto w = OpenWatch(stub_.get(), -1);
  v1::WeightsChunk chunk;
  EXPECT_FALSE(w->reader->Read(&chunk));
  EXPECT_EQ(w->reader->Finish().error_code(), grpc::StatusCode::UNAUTHENTICATED);
  auto ok = OpenWatch(stub_.get(), -1, "s3cret");
  EXPECT_TRUE(ReadVersion(ok->reader.get()).ok());
  ok->context.TryCancel();

  grpc::ClientContext context;
  v1::HealthResponse health;
  EXPECT_EQ(stub_->Health(&context, v1::HealthRequest(), &health).error_code(),
            grpc::StatusCode::UNAUTHENTICATED);
}

TEST_F(LearnerServerTest, OversizeMessageIsRefused) {
  LearnerServerOptions options;
  options.max_receive_message_bytes = 64 << 10;
  StartServer(options);
  std::vector<protocol::Episode> big;
  for (uint64_t s = 0; s < 10; ++s) {
    protocol::Episode e = MakeEpisode("a", 1, s);
    e.steps[0].description = std::string(10000, 'd');
    big.push_back(std::move(e));
  }
  v1::SubmitResponse response;
  const grpc::Status s = Submit(big, &response);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << s.error_message();
  EXPECT_EQ(intake_->pending(), 0u);
  ASSERT_TRUE(Submit({MakeEpisode("a", 1, 0)}, &response).ok());
  EXPECT_EQ(intake_->pending(), 1u);
}

TEST_F(LearnerServerTest, LateJoinerGetsTheCurrentVersionAtOnce) {
  StartServer();
  ASSERT_TRUE(publisher_.Publish(MakeWeightSet(3)).ok());
  const absl::Time start = absl::Now();
  auto w = OpenWatch(stub_.get(), -1);
  absl::StatusOr<protocol::WeightSet> got = ReadVersion(w->reader.get());
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_EQ(got->version, 3);
  EXPECT_LT(absl::Now() - start, absl::Seconds(2));
  EXPECT_TRUE(got->tensors[0].bytes == MakeWeightSet(3).tensors[0].bytes);

  // An actor that already holds version 3 waits for 4.
  auto current = OpenWatch(stub_.get(), 3);
  std::thread publisher([&] {
    absl::SleepFor(absl::Milliseconds(200));
    ASSERT_TRUE(publisher_.Publish(MakeWeightSet(4)).ok());
  });
  got = ReadVersion(current->reader.get());
  publisher.join();
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_EQ(got->version, 4);
  w->context.TryCancel();
  current->context.TryCancel();
}

TEST_F(LearnerServerTest, FiveMiBTensorArrivesChunkedAndByteIdentical) {
  StartServer();
  const protocol::WeightSet set = MakeWeightSet(1, (5 << 20) + 48);
  ASSERT_TRUE(publisher_.Publish(set).ok());
  auto w = OpenWatch(stub_.get(), -1);
  std::vector<size_t> sizes;
  absl::StatusOr<protocol::WeightSet> got = ReadVersion(w->reader.get(), &sizes);
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_EQ(sizes.size(), 7u);  // 6 chunks for 5 MiB + 48 bytes, 1 for the bias
  for (size_t n : sizes) EXPECT_LE(n, protocol::kMaxWeightsChunkBytes);
  ASSERT_EQ(got->tensors.size(), 2u);
  EXPECT_EQ(got->tensors[0].bytes.size(), set.tensors[0].bytes.size());
  EXPECT_TRUE(got->tensors[0].bytes == set.tensors[0].bytes);
  EXPECT_EQ(got->tensors[0].shape, set.tensors[0].shape);
  EXPECT_TRUE(got->tensors[1].bytes == set.tensors[1].bytes);
  w->context.TryCancel();
}

TEST_F(LearnerServerTest, NewVersionIsPushedToThreeWatchers) {
  StartServer();
  ASSERT_TRUE(publisher_.Publish(MakeWeightSet(1)).ok());
  std::vector<std::unique_ptr<Watch>> watches;
  std::vector<absl::StatusOr<protocol::WeightSet>> first(3, absl::UnknownError("")),
      second(3, absl::UnknownError(""));
  std::vector<std::thread> readers;
  absl::Notification all_have_first;
  std::atomic<int> have_first{0};
  for (int i = 0; i < 3; ++i) watches.push_back(OpenWatch(stub_.get(), -1));
  for (int i = 0; i < 3; ++i) {
    readers.emplace_back([&, i] {
      first[i] = ReadVersion(watches[i]->reader.get());
      if (++have_first == 3) all_have_first.Notify();
      second[i] = ReadVersion(watches[i]->reader.get());
    });
  }
  ASSERT_TRUE(all_have_first.WaitForNotificationWithTimeout(absl::Seconds(5)));
  const protocol::WeightSet v2 = MakeWeightSet(2, 64 << 10);
  ASSERT_TRUE(publisher_.Publish(v2).ok());
  for (std::thread& t : readers) t.join();
  for (int i = 0; i < 3; ++i) {
    ASSERT_TRUE(first[i].ok()) << first[i].status();
    EXPECT_EQ(first[i]->version, 1);
    ASSERT_TRUE(second[i].ok()) << second[i].status();
    EXPECT_EQ(second[i]->version, 2);
    EXPECT_TRUE(second[i]->tensors[0].bytes == v2.tensors[0].bytes);
  }
  grpc::ClientContext context;
  v1::HealthResponse health;
  ASSERT_TRUE(stub_->Health(&context, v1::HealthRequest(), &health).ok());
  EXPECT_EQ(health.watchers(), 3);
  EXPECT_EQ(health.weights_version(), 2);
  for (auto& w : watches) w->context.TryCancel();
}

TEST_F(LearnerServerTest, ShutdownEndsOpenStreamsPromptly) {
  StartServer();
  auto w = OpenWatch(stub_.get(), -1);  // nothing published: it just waits
  absl::SleepFor(absl::Milliseconds(100));
  const absl::Time start = absl::Now();
  server_->Shutdown();
  EXPECT_LT(absl::Now() - start, absl::Seconds(1));
  v1::WeightsChunk chunk;
  EXPECT_FALSE(w->reader->Read(&chunk));
  const grpc::Status s = w->reader->Finish();
  EXPECT_TRUE(s.ok() || s.error_code() == grpc::StatusCode::UNAVAILABLE) << s.error_message();
}

TEST_F(LearnerServerTest, BadOptionsAndAddressesAreErrors) {
  LearnerServerOptions options;
  EXPECT_EQ(StartLearnerServer(options).status().code(), absl::StatusCode::kInvalidArgument);
  options.intake = intake_.get();
  options.publisher = &publisher_;
  options.max_send_message_bytes = 1 << 20;  // no room for a 1 MiB chunk
  EXPECT_THAT(std::string(StartLearnerServer(options).status().message()),
              HasSubstr("max_send_message_bytes"));
  options.max_send_message_bytes = 4 << 20;
  options.auth_token = "two words";
  EXPECT_EQ(StartLearnerServer(options).status().code(), absl::StatusCode::kInvalidArgument);
  options.auth_token.clear();
  options.address = "not-an-address:99999";
  EXPECT_EQ(StartLearnerServer(options).status().code(), absl::StatusCode::kUnavailable);
}

TEST_F(LearnerServerTest, PublisherRefusesOldVersionsAndBadSets) {
  ASSERT_TRUE(publisher_.Publish(MakeWeightSet(5)).ok());
  EXPECT_EQ(publisher_.Publish(MakeWeightSet(5)).code(), absl::StatusCode::kFailedPrecondition);
  protocol::WeightSet bad = MakeWeightSet(6);
  bad.tensors[0].shape = {3};
  EXPECT_EQ(publisher_.Publish(bad).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(publisher_.current_version(), 5);
  publisher_.Close();
  EXPECT_EQ(publisher_.WaitNewer(-1, absl::Now() + absl::Seconds(5)), nullptr);
}

}  // namespace
}  // namespace viper::learner
