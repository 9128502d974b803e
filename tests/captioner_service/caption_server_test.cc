// CaptionerService end to end: an in-process server on 127.0.0.1:0 around FakeCaptioner, called
// over real gRPC channels. Covers batching across clients, deadlines, the bounded queue, the cache,
// validation, auth, /metrics and graceful shutdown.
#include "captioner_service/caption_server.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <functional>
#include <limits>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "captioner_service/caption_client.h"
#include "captioner_service/fake_captioner.h"
#include "gmock/gmock.h"
#include "grpcpp/client_context.h"
#include "grpcpp/create_channel.h"
#include "gtest/gtest.h"
#include "opencv2/core.hpp"
#include "opencv2/imgcodecs.hpp"

namespace viper::captioner_service {
namespace {

using ::testing::AllOf;
using ::testing::Each;
using ::testing::Gt;
using ::testing::HasSubstr;
using ::testing::Le;

Image Solid(int w, int h, unsigned char r, unsigned char g, unsigned char b) {
  Image image{w, h, std::string(static_cast<size_t>(w) * h * 3, '\0')};
  for (size_t i = 0; i < image.rgb.size(); i += 3) {
    image.rgb[i] = static_cast<char>(r);
    image.rgb[i + 1] = static_cast<char>(g);
    image.rgb[i + 2] = static_cast<char>(b);
  }
  return image;
}

// A distinct colour per id, so every image has its own expected caption.
Image ColourFor(int id) { return Solid(4, 3, id % 256, (id / 256) % 256, (id * 7) % 256); }

std::string PngOf(const Image& image) {
  cv::Mat bgr(image.height, image.width, CV_8UC3);
  for (int y = 0; y < image.height; ++y) {
    for (int x = 0; x < image.width; ++x) {
      const size_t i = (static_cast<size_t>(y) * image.width + x) * 3;
      bgr.at<cv::Vec3b>(y, x) = cv::Vec3b(image.rgb[i + 2], image.rgb[i + 1], image.rgb[i]);
    }
  }
  std::vector<unsigned char> out;
  EXPECT_TRUE(cv::imencode(".png", bgr, out));
  return std::string(out.begin(), out.end());
}

// GET over a plain socket; returns the body of a 200 answer.
absl::StatusOr<std::string> HttpGet(int port, const std::string& path) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) return absl::InternalError(absl::StrCat("socket: ", strerror(errno)));
  timeval tv{5, 0};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<uint16_t>(port));
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0) {
    close(fd);
    return absl::UnavailableError("connect failed");
  }
  const std::string request =
      absl::StrCat("GET ", path, " HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n");
  if (send(fd, request.data(), request.size(), MSG_NOSIGNAL) !=
      static_cast<ssize_t>(request.size())) {
    close(fd);
    return absl::InternalError("send failed");
  }
  std::string raw;
  char buf[4096];
  ssize_t n;
  while ((n = recv(fd, buf, sizeof(buf), 0)) > 0) raw.append(buf, static_cast<size_t>(n));
  close(fd);
  const size_t body = raw.find("\r\n\r\n");
  if (raw.rfind("HTTP/1.1 200", 0) != 0 || body == std::string::npos) {
    return absl::InternalError(absl::StrCat("unexpected answer: ", raw.substr(0, 200)));
  }
  return raw.substr(body + 4);
}

// The value of one sample line ("name{labels} value") in exposition text; NaN if absent.
double Sample(const std::string& text, const std::string& series) {
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    if (absl::StartsWith(line, series + " ")) {
      double v = 0;
      if (absl::SimpleAtod(line.substr(series.size() + 1), &v)) return v;
    }
  }
  return std::numeric_limits<double>::quiet_NaN();
}

class CaptionServerTest : public ::testing::Test {
 protected:
  void Start(CaptionServerOptions options, FakeCaptionerOptions fake_options = {}) {
    fake_ = std::make_shared<FakeCaptioner>(fake_options);
    absl::StatusOr<std::unique_ptr<CaptionServer>> server = StartCaptionServer(options, fake_);
    ASSERT_TRUE(server.ok()) << server.status();
    server_ = *std::move(server);
    channel_ = CreateCaptionChannel(absl::StrCat("127.0.0.1:", server_->port()));
    stub_ = v1::CaptionerService::NewStub(channel_);
  }

  CaptionClient Client(absl::Duration deadline = absl::Seconds(20), std::string token = "") {
    CaptionClientOptions o;
    o.deadline = deadline;
    o.max_retries = 0;
    o.auth_token = std::move(token);
    return CaptionClient(channel_, o);
  }

  // A raw request the tests can then break in one place.
  static v1::CaptionRequest GoodRequest() {
    return MakeCaptionRequest({ColourFor(1), ColourFor(2)}, CaptionSettings());
  }

  grpc::Status Call(const v1::CaptionRequest& request, v1::CaptionResponse* response,
                    absl::Duration deadline = absl::Seconds(20)) {
    grpc::ClientContext context;
    context.set_deadline(absl::ToChronoTime(absl::Now() + deadline));
    return stub_->Caption(&context, request, response);
  }

  void ExpectServes() {
    v1::CaptionResponse response;
    const grpc::Status s = Call(GoodRequest(), &response);
    ASSERT_TRUE(s.ok()) << s.error_message();
    ASSERT_EQ(response.captions_size(), 2);
    EXPECT_EQ(response.captions(0).text(), FakeCaptioner::CaptionFor(ColourFor(1)));
  }

  std::shared_ptr<FakeCaptioner> fake_;
  std::unique_ptr<CaptionServer> server_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::CaptionerService::Stub> stub_;
};

TEST_F(CaptionServerTest, ConcurrentClientsAreBatchedAndEachGetsItsOwnCaption) {
  CaptionServerOptions options;
  options.max_batch = 8;
  options.max_wait = absl::Milliseconds(5);
  FakeCaptionerOptions fake;
  fake.latency_per_batch = absl::Milliseconds(20);
  Start(options, fake);
  constexpr int kClients = 16, kCallsEach = 4, kImagesPerCall = 2;
  std::atomic<int> wrong{0}, failed{0};
  std::vector<std::thread> threads;
  for (int c = 0; c < kClients; ++c) {
    threads.emplace_back([&, c] {
      CaptionClient client = Client();
      for (int k = 0; k < kCallsEach; ++k) {
        std::vector<Image> images;
        for (int j = 0; j < kImagesPerCall; ++j) {
          images.push_back(ColourFor(1 + (c * kCallsEach + k) * kImagesPerCall + j));
        }
        absl::StatusOr<std::vector<CaptionResult>> out = client.Caption(images, CaptionSettings());
        if (!out.ok()) {
          ADD_FAILURE() << out.status();
          ++failed;
          continue;
        }
        for (int j = 0; j < kImagesPerCall; ++j) {
          if ((*out)[j].text != FakeCaptioner::CaptionFor(images[j]) || (*out)[j].cached) ++wrong;
        }
      }
    });
  }
  for (std::thread& t : threads) t.join();
  EXPECT_EQ(failed.load(), 0);
  EXPECT_EQ(wrong.load(), 0);
  const std::vector<int> sizes = fake_->batch_sizes();
  int total = 0;
  int largest = 0;
  for (int s : sizes) {
    total += s;
    largest = std::max(largest, s);
  }
  EXPECT_EQ(total, kClients * kCallsEach * kImagesPerCall);
  EXPECT_GT(largest, 1) << "no batching happened";
  EXPECT_THAT(sizes, Each(AllOf(Gt(0), Le(8))));
  EXPECT_LT(sizes.size(), static_cast<size_t>(total));
}

TEST_F(CaptionServerTest, LoneRequestIsAnsweredAfterMaxWait) {
  CaptionServerOptions options;
  options.max_wait = absl::Milliseconds(100);
  Start(options);
  CaptionClient client = Client();
  const absl::Time start = absl::Now();
  absl::StatusOr<std::vector<CaptionResult>> out = client.Caption({ColourFor(5)}, {});
  const absl::Duration took = absl::Now() - start;
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_GE(took, absl::Milliseconds(95));
  EXPECT_LT(took, absl::Seconds(3));
  EXPECT_THAT(fake_->batch_sizes(), ::testing::ElementsAre(1));
}

TEST_F(CaptionServerTest, ExpiredRequestIsDeadlineExceededAndItsImagesAreDropped) {
  CaptionServerOptions options;
  options.max_batch = 1;
  options.max_wait = absl::ZeroDuration();
  Start(options);
  fake_->Pause();
  std::thread running([&] { EXPECT_TRUE(Client().Caption({ColourFor(1)}, {}).ok()); });
  ASSERT_TRUE(fake_->WaitForCalls(1, absl::Seconds(10)));
  const absl::Time start = absl::Now();
  absl::StatusOr<std::vector<CaptionResult>> late =
      Client(absl::Milliseconds(200)).Caption({ColourFor(2), ColourFor(3)}, {});
  EXPECT_EQ(late.status().code(), absl::StatusCode::kDeadlineExceeded) << late.status();
  EXPECT_LT(absl::Now() - start, absl::Seconds(3));
  // The server gave up on the call too and took its images out of the queue.
  for (int i = 0; i < 200 && server_->service().batcher().queued_images() > 0; ++i) {
    absl::SleepFor(absl::Milliseconds(10));
  }
  EXPECT_EQ(server_->service().batcher().queued_images(), 0);
  fake_->Resume();
  running.join();
  EXPECT_EQ(fake_->images_captioned(), 1);  // only the blocker, never the late two
  ExpectServes();
  // The handler counts the call after it has dropped the images and returned: on a busy machine
  // that can come after the checks above, so wait for it (up to 2 s) as for the queue.
  std::string text = server_->metrics_registry().Expose();
  for (int i = 0; i < 200 && std::isnan(Sample(text, "viper_captioner_requests_total{code=\"DEADLINE_EXCEEDED\"}"));
       ++i) {
    absl::SleepFor(absl::Milliseconds(10));
    text = server_->metrics_registry().Expose();
  }
  EXPECT_EQ(Sample(text, "viper_captioner_dropped_images_total"), 2);
  // A client's deadline reaches the server as a relative timeout, so the server's copy ends a
  // little later and the client's cancellation arrives first: that is still the deadline's.
  EXPECT_EQ(Sample(text, "viper_captioner_requests_total{code=\"DEADLINE_EXCEEDED\"}"), 1)
      << "CANCELLED: " << Sample(text, "viper_captioner_requests_total{code=\"CANCELLED\"}");
}

TEST_F(CaptionServerTest, FullQueueIsResourceExhaustedAtOnce) {
  CaptionServerOptions options;
  options.max_batch = 1;
  options.max_wait = absl::ZeroDuration();
  options.max_queued_images = 4;
  options.max_images_per_request = 4;
  Start(options);
  fake_->Pause();
  std::thread running([&] { EXPECT_TRUE(Client().Caption({ColourFor(1)}, {}).ok()); });
  ASSERT_TRUE(fake_->WaitForCalls(1, absl::Seconds(10)));
  std::thread queued([&] {
    EXPECT_TRUE(
        Client().Caption({ColourFor(2), ColourFor(3), ColourFor(4), ColourFor(5)}, {}).ok());
  });
  while (server_->service().batcher().queued_images() < 4) absl::SleepFor(absl::Milliseconds(2));
  const absl::Time start = absl::Now();
  const int64_t prepared = fake_->images_prepared();
  EXPECT_EQ(prepared, 5);
  absl::StatusOr<std::vector<CaptionResult>> refused = Client().Caption({ColourFor(6)}, {});
  EXPECT_LT(absl::Now() - start, absl::Seconds(1));
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kResourceExhausted) << refused.status();
  EXPECT_THAT(refused.status().message(), HasSubstr("queue is full (4 of 4 images queued"));
  EXPECT_EQ(fake_->images_prepared(), prepared) << "a refused request's frames are not prepared";
  fake_->Resume();
  running.join();
  queued.join();
  ExpectServes();
}

TEST_F(CaptionServerTest, CacheHitIsMarkedAndSkipsTheCaptioner) {
  Start(CaptionServerOptions());
  CaptionClient client = Client();
  absl::StatusOr<std::vector<CaptionResult>> first = client.Caption({ColourFor(7)}, {});
  ASSERT_TRUE(first.ok()) << first.status();
  EXPECT_FALSE((*first)[0].cached);
  const int calls = static_cast<int>(fake_->calls().size());

  absl::StatusOr<std::vector<CaptionResult>> again = client.Caption({ColourFor(7)}, {});
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_TRUE((*again)[0].cached);
  EXPECT_EQ((*again)[0].text, (*first)[0].text);
  EXPECT_EQ(static_cast<int>(fake_->calls().size()), calls);  // the captioner was not called

  // A PNG of the same pixels is the same image.
  v1::CaptionRequest png = MakeCaptionRequest({ColourFor(7)}, {});
  png.mutable_images(0)->set_encoded(PngOf(ColourFor(7)));
  v1::CaptionResponse response;
  ASSERT_TRUE(Call(png, &response).ok());
  EXPECT_TRUE(response.captions(0).cached());
  EXPECT_EQ(response.captions(0).text(), (*first)[0].text);

  // Mixed call: cached one marked, new one captioned; other settings are another cache entry.
  absl::StatusOr<std::vector<CaptionResult>> mixed =
      client.Caption({ColourFor(7), ColourFor(8)}, {});
  ASSERT_TRUE(mixed.ok()) << mixed.status();
  EXPECT_TRUE((*mixed)[0].cached);
  EXPECT_FALSE((*mixed)[1].cached);
  EXPECT_EQ((*mixed)[1].text, FakeCaptioner::CaptionFor(ColourFor(8)));
  CaptionSettings beams;
  beams.num_beams = 3;
  absl::StatusOr<std::vector<CaptionResult>> other = client.Caption({ColourFor(7)}, beams);
  ASSERT_TRUE(other.ok()) << other.status();
  EXPECT_FALSE((*other)[0].cached);
  EXPECT_EQ(client.model_id(), fake_->model_id());

  const std::string text = server_->metrics_registry().Expose();
  EXPECT_EQ(Sample(text, "viper_captioner_cache_hits_total"), 3);
  EXPECT_EQ(Sample(text, "viper_captioner_cache_misses_total"), 3);
}

TEST_F(CaptionServerTest, BadInputIsInvalidArgumentAndTheServerKeepsServing) {
  CaptionServerOptions options;
  options.image_limits = {64, 48};
  options.max_images_per_request = 3;
  Start(options);
  struct Case {
    const char* name;
    std::function<void(v1::CaptionRequest&)> mutate;
    const char* message;
  };
  const std::vector<Case> cases = {
      {"protocol", [](v1::CaptionRequest& r) { r.set_protocol_version(7); },
       "protocol_version 7 is not supported"},
      {"no images", [](v1::CaptionRequest& r) { r.clear_images(); }, "images is empty"},
      {"too many images",
       [](v1::CaptionRequest& r) {
         for (int i = 0; i < 2; ++i) *r.add_images() = r.images(0);
       },
       "images has 4 entries (max 3)"},
      {"undecodable",
       [](v1::CaptionRequest& r) { r.mutable_images(1)->set_encoded("GIF89a not really"); },
       "images[1].encoded is not a PNG or JPEG"},
      {"corrupt png",
       [](v1::CaptionRequest& r) {
         std::string png = PngOf(ColourFor(1));
         png.resize(png.size() - 20);
         png += std::string(20, '\x55');
         r.mutable_images(0)->set_encoded(png);
       },
       "images[0].encoded (PNG, 4x3) cannot be decoded"},
      {"png too wide",
       [](v1::CaptionRequest& r) {
         r.mutable_images(0)->set_encoded(PngOf(Solid(65, 2, 1, 1, 1)));
       },
       "65x2, over the server's limit of 64x48"},
      {"zero width",
       [](v1::CaptionRequest& r) { r.mutable_images(1)->mutable_raw()->set_width(0); },
       "images[1].raw is 0x3"},
      {"raw too tall",
       [](v1::CaptionRequest& r) {
         v1::RawImage* raw = r.mutable_images(0)->mutable_raw();
         raw->set_width(1);
         raw->set_height(49);
         raw->set_rgb(std::string(49 * 3, '\0'));
       },
       "images[0].raw is 1x49, over the server's limit of 64x48"},
      {"rgb size",
       [](v1::CaptionRequest& r) { r.mutable_images(1)->mutable_raw()->mutable_rgb()->pop_back(); },
       "images[1].raw.rgb has 35 bytes, expected width*height*3 = 4*3*3 = 36"},
      {"neither", [](v1::CaptionRequest& r) { r.mutable_images(0)->Clear(); },
       "images[0] has neither encoded nor raw set"},
      {"empty task", [](v1::CaptionRequest& r) { r.clear_task(); }, "task is empty"},
      {"unknown task", [](v1::CaptionRequest& r) { r.set_task("<OD>"); },
       "task \"<OD>\" is not supported by model fake-captioner"},
      {"no generation", [](v1::CaptionRequest& r) { r.clear_generation(); },
       "generation is missing"},
      {"max_new_tokens",
       [](v1::CaptionRequest& r) { r.mutable_generation()->set_max_new_tokens(0); },
       "generation.max_new_tokens must be in 1..1024, got 0"},
      {"too many tokens",
       [](v1::CaptionRequest& r) { r.mutable_generation()->set_max_new_tokens(5000); },
       "generation.max_new_tokens must be in 1..1024, got 5000"},
      {"num_beams", [](v1::CaptionRequest& r) { r.mutable_generation()->set_num_beams(9); },
       "generation.num_beams must be in 1..8, got 9"},
      {"penalty nan",
       [](v1::CaptionRequest& r) { r.mutable_generation()->set_repetition_penalty(std::nan("")); },
       "generation.repetition_penalty must be in (0, 10]"},
      {"penalty negative",
       [](v1::CaptionRequest& r) { r.mutable_generation()->set_repetition_penalty(-1); },
       "generation.repetition_penalty must be in (0, 10], got -1"},
      {"ngram", [](v1::CaptionRequest& r) { r.mutable_generation()->set_no_repeat_ngram_size(-2); },
       "generation.no_repeat_ngram_size must be in 0..64, got -2"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    v1::CaptionRequest request = GoodRequest();
    c.mutate(request);
    v1::CaptionResponse response;
    const grpc::Status s = Call(request, &response);
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << s.error_message();
    EXPECT_THAT(s.error_message(), HasSubstr(c.message));
    EXPECT_EQ(response.captions_size(), 0);
    ExpectServes();
  }
  EXPECT_EQ(Sample(server_->metrics_registry().Expose(),
                   "viper_captioner_requests_total{code=\"INVALID_ARGUMENT\"}"),
            static_cast<double>(cases.size()));
}

TEST_F(CaptionServerTest, OversizedMessageIsRefusedByGrpc) {
  CaptionServerOptions options;
  options.max_receive_message_bytes = 64 << 10;
  Start(options);
  absl::StatusOr<std::vector<CaptionResult>> out = Client().Caption({Solid(200, 200, 1, 2, 3)}, {});
  EXPECT_EQ(out.status().code(), absl::StatusCode::kResourceExhausted) << out.status();
  ExpectServes();
}

TEST_F(CaptionServerTest, BearerTokenIsRequiredWhenConfigured) {
  CaptionServerOptions options;
  options.auth_token = "s3cret-token";
  Start(options);
  absl::StatusOr<std::vector<CaptionResult>> none = Client().Caption({ColourFor(1)}, {});
  EXPECT_EQ(none.status().code(), absl::StatusCode::kUnauthenticated) << none.status();
  absl::StatusOr<std::vector<CaptionResult>> wrong =
      Client(absl::Seconds(20), "guess").Caption({ColourFor(1)}, {});
  EXPECT_EQ(wrong.status().code(), absl::StatusCode::kUnauthenticated);
  EXPECT_THAT(wrong.status().message(), ::testing::Not(HasSubstr("s3cret")));
  CaptionClient good = Client(absl::Seconds(20), "s3cret-token");
  absl::StatusOr<std::vector<CaptionResult>> ok = good.Caption({ColourFor(1)}, {});
  ASSERT_TRUE(ok.ok()) << ok.status();
  EXPECT_EQ((*ok)[0].text, FakeCaptioner::CaptionFor(ColourFor(1)));
  EXPECT_EQ(Client().Health().status().code(), absl::StatusCode::kUnauthenticated);
  EXPECT_TRUE(good.Health().ok());
  // Validation is not reached without the token.
  v1::CaptionRequest bad = GoodRequest();
  bad.set_protocol_version(9);
  v1::CaptionResponse response;
  EXPECT_EQ(Call(bad, &response).error_code(), grpc::StatusCode::UNAUTHENTICATED);
}

TEST_F(CaptionServerTest, HealthReportsModelAndLimits) {
  CaptionServerOptions options;
  options.max_batch = 12;
  Start(options);
  absl::StatusOr<v1::HealthResponse> health = Client().Health();
  ASSERT_TRUE(health.ok()) << health.status();
  EXPECT_TRUE(health->serving());
  EXPECT_EQ(health->model_id(), fake_->model_id());
  EXPECT_EQ(health->max_batch(), 12);
  EXPECT_EQ(health->max_queued_images(), options.max_queued_images);
  EXPECT_EQ(health->queued_images(), 0);
}

TEST_F(CaptionServerTest, MetricsEndpointExposesTheServiceFamilies) {
  CaptionServerOptions options;
  options.metrics_address = "127.0.0.1:0";
  options.max_wait = absl::Milliseconds(1);
  Start(options);
  ASSERT_GT(server_->metrics_port(), 0);
  CaptionClient client = Client();
  ASSERT_TRUE(client.Caption({ColourFor(1), ColourFor(2)}, {}).ok());
  ASSERT_TRUE(client.Caption({ColourFor(1)}, {}).ok());  // cache hit
  v1::CaptionRequest bad = GoodRequest();
  bad.clear_task();
  v1::CaptionResponse response;
  ASSERT_EQ(Call(bad, &response).error_code(), grpc::StatusCode::INVALID_ARGUMENT);

  absl::StatusOr<std::string> text = HttpGet(server_->metrics_port(), "/metrics");
  ASSERT_TRUE(text.ok()) << text.status();
  for (const char* family :
       {"viper_captioner_requests_total", "viper_captioner_images_total",
        "viper_captioner_batch_size", "viper_captioner_queue_wait_seconds",
        "viper_captioner_request_latency_seconds", "viper_captioner_cache_hits_total",
        "viper_captioner_cache_misses_total", "viper_captioner_queue_depth"}) {
    EXPECT_THAT(*text, HasSubstr(absl::StrCat("# TYPE ", family, " "))) << family;
  }
  EXPECT_EQ(Sample(*text, "viper_captioner_requests_total{code=\"OK\"}"), 2);
  EXPECT_EQ(Sample(*text, "viper_captioner_requests_total{code=\"INVALID_ARGUMENT\"}"), 1);
  EXPECT_EQ(Sample(*text, "viper_captioner_images_total"), 3);
  EXPECT_EQ(Sample(*text, "viper_captioner_cache_hits_total"), 1);
  EXPECT_EQ(Sample(*text, "viper_captioner_cache_misses_total"), 2);
  EXPECT_EQ(Sample(*text, "viper_captioner_queue_depth"), 0);
  EXPECT_EQ(Sample(*text, "viper_captioner_cache_entries"), 2);
  // Two images captioned in one or two batches; every queued image waited, none for long.
  const double batches = Sample(*text, "viper_captioner_batch_size_count");
  EXPECT_TRUE(batches == 1 || batches == 2) << batches;
  EXPECT_EQ(Sample(*text, "viper_captioner_batch_size_sum"), 2);
  EXPECT_EQ(Sample(*text, "viper_captioner_queue_wait_seconds_count"), 2);
  EXPECT_LT(Sample(*text, "viper_captioner_queue_wait_seconds_sum"), 2.0);
  EXPECT_EQ(Sample(*text, "viper_captioner_request_latency_seconds_count"), 2);
  const double latency = Sample(*text, "viper_captioner_request_latency_seconds_sum");
  EXPECT_GT(latency, 0);
  EXPECT_LT(latency, 5);
  EXPECT_EQ(Sample(*text, "viper_captioner_request_latency_seconds_bucket{le=\"+Inf\"}"), 2);
}

TEST_F(CaptionServerTest, ShutdownLetsInFlightRequestsFinish) {
  CaptionServerOptions options;
  options.max_batch = 1;
  options.max_wait = absl::ZeroDuration();
  Start(options);
  fake_->Pause();
  absl::StatusOr<std::vector<CaptionResult>> running_result, queued_result;
  std::thread running([&] { running_result = Client().Caption({ColourFor(1)}, {}); });
  ASSERT_TRUE(fake_->WaitForCalls(1, absl::Seconds(10)));
  std::thread queued([&] { queued_result = Client().Caption({ColourFor(2)}, {}); });
  while (server_->service().batcher().queued_images() < 1) absl::SleepFor(absl::Milliseconds(2));

  std::atomic<bool> shut{false};
  std::thread stopper([&] {
    server_->Shutdown();
    shut = true;
  });
  absl::SleepFor(absl::Milliseconds(200));
  EXPECT_FALSE(shut.load());  // still waiting for the two calls
  // New calls are refused meanwhile.
  absl::StatusOr<std::vector<CaptionResult>> late =
      Client(absl::Seconds(2)).Caption({ColourFor(3)}, {});
  EXPECT_FALSE(late.ok());
  EXPECT_EQ(late.status().code(), absl::StatusCode::kUnavailable) << late.status();

  fake_->Resume();
  stopper.join();
  running.join();
  queued.join();
  ASSERT_TRUE(running_result.ok()) << running_result.status();
  ASSERT_TRUE(queued_result.ok()) << queued_result.status();
  EXPECT_EQ((*running_result)[0].text, FakeCaptioner::CaptionFor(ColourFor(1)));
  EXPECT_EQ((*queued_result)[0].text, FakeCaptioner::CaptionFor(ColourFor(2)));
  EXPECT_EQ(fake_->images_captioned(), 2);
  server_->Shutdown();  // idempotent
}

TEST_F(CaptionServerTest, ShutdownGraceCancelsCallsThatDoNotFinish) {
  CaptionServerOptions options;
  options.max_batch = 1;
  options.max_wait = absl::ZeroDuration();
  options.shutdown_grace = absl::Milliseconds(200);
  Start(options);
  fake_->Pause();
  absl::Time answered;
  absl::Status running_status;
  std::thread running([&] {
    running_status = Client().Caption({ColourFor(1)}, {}).status();
    answered = absl::Now();
  });
  ASSERT_TRUE(fake_->WaitForCalls(1, absl::Seconds(10)));
  std::thread resumer([&] {
    absl::SleepFor(absl::Seconds(1));
    fake_->Resume();  // the worker must finish its batch before Shutdown can join it
  });
  const absl::Time start = absl::Now();
  server_->Shutdown();
  EXPECT_LT(absl::Now() - start, absl::Seconds(10));
  running.join();
  resumer.join();
  // Answered when the grace period ran out, not when the captioner finished a second later.
  EXPECT_FALSE(running_status.ok());
  EXPECT_LT(answered - start, absl::Milliseconds(900)) << running_status;
}

TEST_F(CaptionServerTest, CaptionerFailureIsReportedAndTheServerRecovers) {
  Start(CaptionServerOptions());
  fake_->FailNextCall(absl::InternalError("model exploded"));
  absl::StatusOr<std::vector<CaptionResult>> failed = Client().Caption({ColourFor(9)}, {});
  EXPECT_EQ(failed.status().code(), absl::StatusCode::kInternal);
  EXPECT_THAT(failed.status().message(), HasSubstr("model exploded"));
  ExpectServes();
  // A failed caption is not cached.
  absl::StatusOr<std::vector<CaptionResult>> again = Client().Caption({ColourFor(9)}, {});
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_FALSE((*again)[0].cached);
  EXPECT_EQ((*again)[0].text, FakeCaptioner::CaptionFor(ColourFor(9)));
}

TEST(CaptionServerOptionsTest, InvalidOptionsAreRejected) {
  auto fake = std::make_shared<FakeCaptioner>();
  CaptionServerOptions options;
  options.max_batch = 0;
  EXPECT_THAT(StartCaptionServer(options, fake).status().message(), HasSubstr("max_batch"));
  options = CaptionServerOptions();
  options.max_queued_images = 10;  // smaller than max_images_per_request (64)
  EXPECT_THAT(StartCaptionServer(options, fake).status().message(),
              HasSubstr("max_queued_images must be in 64.."));
  options = CaptionServerOptions();
  options.auth_token = "has space";
  EXPECT_EQ(StartCaptionServer(options, fake).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(StartCaptionServer(CaptionServerOptions(), nullptr).status().code(),
            absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace viper::captioner_service
