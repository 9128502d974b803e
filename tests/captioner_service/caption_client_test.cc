// CaptionClient's retry policy against a gMock of the generated stub interface: UNAVAILABLE is
// retried with growing, jittered waits; every other error is returned at once, code and message
// intact.
#include "captioner_service/caption_client.h"

#include <memory>
#include <string>
#include <vector>

#include "absl/time/clock.h"
#include "gmock/gmock.h"
#include "grpcpp/client_context.h"
#include "gtest/gtest.h"

namespace viper::captioner_service {
namespace {

using ::testing::_;
using ::testing::DoAll;
using ::testing::ElementsAre;
using ::testing::Invoke;
using ::testing::Return;
using ::testing::SetArgPointee;

using Response = v1::CaptionResponse;

class MockStub : public v1::CaptionerService::StubInterface {
 public:
  MOCK_METHOD(grpc::Status, Caption,
              (grpc::ClientContext*, const v1::CaptionRequest&, v1::CaptionResponse*), (override));
  MOCK_METHOD(grpc::Status, Health,
              (grpc::ClientContext*, const v1::HealthRequest&, v1::HealthResponse*), (override));
  // The async entry points are unused by CaptionClient; mocked only to make the class concrete.
  MOCK_METHOD(grpc::ClientAsyncResponseReaderInterface<Response>*, AsyncCaptionRaw,
              (grpc::ClientContext*, const v1::CaptionRequest&, grpc::CompletionQueue*),
              (override));
  MOCK_METHOD(grpc::ClientAsyncResponseReaderInterface<Response>*, PrepareAsyncCaptionRaw,
              (grpc::ClientContext*, const v1::CaptionRequest&, grpc::CompletionQueue*),
              (override));
  MOCK_METHOD(grpc::ClientAsyncResponseReaderInterface<v1::HealthResponse>*, AsyncHealthRaw,
              (grpc::ClientContext*, const v1::HealthRequest&, grpc::CompletionQueue*), (override));
  MOCK_METHOD(grpc::ClientAsyncResponseReaderInterface<v1::HealthResponse>*, PrepareAsyncHealthRaw,
              (grpc::ClientContext*, const v1::HealthRequest&, grpc::CompletionQueue*), (override));
};

Image Pixel(unsigned char v) { return Image{1, 1, std::string(3, static_cast<char>(v))}; }

Response Answer(std::vector<std::string> texts) {
  Response r;
  for (std::string& t : texts) r.add_captions()->set_text(std::move(t));
  r.set_model_id("florence-2-base@abc");
  return r;
}

const grpc::Status kUnavailable(grpc::StatusCode::UNAVAILABLE, "connection refused");

class CaptionClientTest : public ::testing::Test {
 protected:
  // Builds a client over a fresh mock whose waits are recorded instead of slept.
  CaptionClient MakeClient(CaptionClientOptions options = {}) {
    auto stub = std::make_unique<MockStub>();
    stub_ = stub.get();
    options.jitter_seed = 42;
    options.sleep = [this](absl::Duration d) { sleeps_.push_back(d); };
    return CaptionClient(std::move(stub), options);
  }

  MockStub* stub_ = nullptr;
  std::vector<absl::Duration> sleeps_;
};

TEST_F(CaptionClientTest, RetriesUnavailableWithBackoffThenSucceeds) {
  CaptionClientOptions options;
  options.initial_backoff = absl::Milliseconds(100);
  options.max_backoff = absl::Seconds(1);
  CaptionClient client = MakeClient(options);
  EXPECT_CALL(*stub_, Caption(_, _, _))
      .WillOnce(Return(kUnavailable))
      .WillOnce(Return(kUnavailable))
      .WillOnce(
          DoAll(SetArgPointee<2>(Answer({"a red cube", "a blue ball"})), Return(grpc::Status::OK)));
  absl::StatusOr<std::vector<CaptionResult>> out = client.Caption({Pixel(1), Pixel(2)}, {});
  ASSERT_TRUE(out.ok()) << out.status();
  ASSERT_EQ(out->size(), 2u);
  EXPECT_EQ((*out)[0].text, "a red cube");
  EXPECT_EQ((*out)[1].text, "a blue ball");
  EXPECT_EQ(client.model_id(), "florence-2-base@abc");
  // Two waits: jittered within [b/2, b] of 100 ms, then of 200 ms.
  ASSERT_EQ(sleeps_.size(), 2u);
  EXPECT_GE(sleeps_[0], absl::Milliseconds(50));
  EXPECT_LE(sleeps_[0], absl::Milliseconds(100));
  EXPECT_GE(sleeps_[1], absl::Milliseconds(100));
  EXPECT_LE(sleeps_[1], absl::Milliseconds(200));
}

TEST_F(CaptionClientTest, InvalidArgumentIsNotRetriedAndKeepsCodeAndMessage) {
  CaptionClient client = MakeClient();
  EXPECT_CALL(*stub_, Caption(_, _, _))
      .WillOnce(Return(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                                    "images[0].raw.rgb has 2 bytes, expected 3")));
  absl::StatusOr<std::vector<CaptionResult>> out = client.Caption({Pixel(1)}, {});
  EXPECT_EQ(out.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(out.status().message(), "images[0].raw.rgb has 2 bytes, expected 3");
  EXPECT_TRUE(sleeps_.empty());
}

TEST_F(CaptionClientTest, OnlyUnavailableIsRetried) {
  for (grpc::StatusCode code :
       {grpc::StatusCode::RESOURCE_EXHAUSTED, grpc::StatusCode::DEADLINE_EXCEEDED,
        grpc::StatusCode::UNAUTHENTICATED, grpc::StatusCode::INTERNAL}) {
    CaptionClient client = MakeClient();
    EXPECT_CALL(*stub_, Caption(_, _, _)).WillOnce(Return(grpc::Status(code, "no")));
    absl::StatusOr<std::vector<CaptionResult>> out = client.Caption({Pixel(1)}, {});
    EXPECT_EQ(static_cast<int>(out.status().code()), static_cast<int>(code));
    ::testing::Mock::VerifyAndClearExpectations(stub_);
  }
  EXPECT_TRUE(sleeps_.empty());
}

TEST_F(CaptionClientTest, AnAttemptThatRunsOutOfItsOwnTimeIsRetried) {
  // A connection a partition left dead hangs its attempt until the attempt's deadline; the call
  // still has time, so it tries again (the call's own DEADLINE_EXCEEDED is not retried: above).
  CaptionClientOptions options;
  options.deadline = absl::Seconds(60);
  options.attempt_timeout = absl::Seconds(2);
  CaptionClient client = MakeClient(options);
  std::chrono::system_clock::time_point first_deadline;
  EXPECT_CALL(*stub_, Caption(_, _, _))
      .WillOnce([&](grpc::ClientContext* context, const v1::CaptionRequest&, v1::CaptionResponse*) {
        first_deadline = context->deadline();
        return grpc::Status(grpc::StatusCode::DEADLINE_EXCEEDED, "Deadline Exceeded");
      })
      .WillOnce(DoAll(SetArgPointee<2>(Answer({"a red cube"})), Return(grpc::Status::OK)));
  const auto start = std::chrono::system_clock::now();
  absl::StatusOr<std::vector<CaptionResult>> out = client.Caption({Pixel(1)}, {});
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ((*out)[0].text, "a red cube");
  EXPECT_LE(first_deadline - start, std::chrono::seconds(3));  // the attempt's, not the call's
  EXPECT_EQ(sleeps_.size(), 1u);
}

TEST_F(CaptionClientTest, GivesUpAfterMaxRetriesWithTheLastError) {
  CaptionClientOptions options;
  options.max_retries = 3;
  options.initial_backoff = absl::Milliseconds(100);
  options.max_backoff = absl::Milliseconds(250);
  CaptionClient client = MakeClient(options);
  EXPECT_CALL(*stub_, Caption(_, _, _)).Times(4).WillRepeatedly(Return(kUnavailable));
  absl::StatusOr<std::vector<CaptionResult>> out = client.Caption({Pixel(1)}, {});
  EXPECT_EQ(out.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_EQ(out.status().message(), "connection refused");
  ASSERT_EQ(sleeps_.size(), 3u);
  EXPECT_LE(sleeps_[2], absl::Milliseconds(250));  // capped at max_backoff
  EXPECT_GE(sleeps_[2], absl::Milliseconds(125));
}

TEST_F(CaptionClientTest, DoesNotWaitPastTheDeadline) {
  CaptionClientOptions options;
  options.deadline = absl::Milliseconds(300);
  options.max_retries = 100;
  options.initial_backoff = absl::Seconds(1);
  options.max_backoff = absl::Seconds(1);
  CaptionClient client = MakeClient(options);
  EXPECT_CALL(*stub_, Caption(_, _, _)).WillOnce(Return(kUnavailable));
  EXPECT_EQ(client.Caption({Pixel(1)}, {}).status().code(), absl::StatusCode::kUnavailable);
  EXPECT_TRUE(sleeps_.empty());
}

TEST_F(CaptionClientTest, SendsRawRgbSettingsAndADeadline) {
  CaptionClientOptions options;
  options.deadline = absl::Seconds(7);
  CaptionClient client = MakeClient(options);
  CaptionSettings settings;
  settings.task = "<CAPTION>";
  settings.num_beams = 3;
  settings.max_new_tokens = 20;
  settings.repetition_penalty = 1.5;
  settings.no_repeat_ngram_size = 2;
  const absl::Time before = absl::Now();
  EXPECT_CALL(*stub_, Caption(_, _, _))
      .WillOnce(Invoke(
          [&](grpc::ClientContext* context, const v1::CaptionRequest& request, Response* response) {
            const absl::Time deadline = absl::FromChrono(context->deadline());
            EXPECT_GE(deadline, before + absl::Seconds(6));
            EXPECT_LE(deadline, absl::Now() + absl::Seconds(7));
            EXPECT_EQ(request.protocol_version(), 1u);
            EXPECT_EQ(request.task(), "<CAPTION>");
            EXPECT_EQ(request.generation().num_beams(), 3);
            EXPECT_EQ(request.generation().max_new_tokens(), 20);
            EXPECT_EQ(request.generation().repetition_penalty(), 1.5);
            EXPECT_EQ(request.generation().no_repeat_ngram_size(), 2);
            EXPECT_EQ(request.images_size(), 1);
            EXPECT_EQ(request.images(0).raw().width(), 1);
            EXPECT_EQ(request.images(0).raw().rgb(), std::string(3, '\x07'));
            *response = Answer({"x"});
            response->mutable_captions(0)->set_cached(true);
            return grpc::Status::OK;
          }));
  absl::StatusOr<std::vector<CaptionResult>> out = client.Caption({Pixel(7)}, settings);
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_TRUE((*out)[0].cached);
}

TEST_F(CaptionClientTest, WrongCaptionCountIsAnError) {
  CaptionClient client = MakeClient();
  EXPECT_CALL(*stub_, Caption(_, _, _))
      .WillOnce(DoAll(SetArgPointee<2>(Answer({"only one"})), Return(grpc::Status::OK)));
  absl::StatusOr<std::vector<CaptionResult>> out = client.Caption({Pixel(1), Pixel(2)}, {});
  EXPECT_EQ(out.status().code(), absl::StatusCode::kInternal);
}

TEST_F(CaptionClientTest, InvalidOptionsAreReported) {
  CaptionClientOptions options;
  options.max_retries = -1;
  CaptionClient client = MakeClient(options);
  EXPECT_CALL(*stub_, Caption(_, _, _)).Times(0);
  EXPECT_EQ(client.Caption({Pixel(1)}, {}).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(FromGrpcStatusTest, KeepsCodeAndMessage) {
  const absl::Status s =
      FromGrpcStatus(grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED, "queue is full"));
  EXPECT_EQ(s.code(), absl::StatusCode::kResourceExhausted);
  EXPECT_EQ(s.message(), "queue is full");
  EXPECT_TRUE(FromGrpcStatus(grpc::Status::OK).ok());
}

}  // namespace
}  // namespace viper::captioner_service
