// The captioner service's parts without gRPC: LRU cache, cache keys, image decoding and
// validation, and the Batcher (batch forming, max_wait, grouping by settings, failures).
#include <atomic>
#include <memory>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "captioner_service/caption_server.h"
#include "captioner_service/fake_captioner.h"
#include "captioner_service/image_input.h"
#include "common/metrics/metrics.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "opencv2/core.hpp"
#include "opencv2/imgcodecs.hpp"

namespace viper::captioner_service {
namespace {

using ::testing::_;
using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::Return;

Image Solid(int w, int h, unsigned char r, unsigned char g, unsigned char b) {
  Image image{w, h, std::string(static_cast<size_t>(w) * h * 3, '\0')};
  for (size_t i = 0; i < image.rgb.size(); i += 3) {
    image.rgb[i] = static_cast<char>(r);
    image.rgb[i + 1] = static_cast<char>(g);
    image.rgb[i + 2] = static_cast<char>(b);
  }
  return image;
}

// Encodes an RGB image with OpenCV (which wants BGR).
std::string Encode(const Image& image, const std::string& ext) {
  cv::Mat bgr(image.height, image.width, CV_8UC3);
  for (int y = 0; y < image.height; ++y) {
    for (int x = 0; x < image.width; ++x) {
      const size_t i = (static_cast<size_t>(y) * image.width + x) * 3;
      bgr.at<cv::Vec3b>(y, x) = cv::Vec3b(image.rgb[i + 2], image.rgb[i + 1], image.rgb[i]);
    }
  }
  std::vector<unsigned char> out;
  EXPECT_TRUE(cv::imencode(ext, bgr, out));
  return std::string(out.begin(), out.end());
}

v1::Image EncodedProto(std::string bytes) {
  v1::Image image;
  image.set_encoded(std::move(bytes));
  return image;
}

v1::Image RawProto(int w, int h, std::string rgb) {
  v1::Image image;
  image.mutable_raw()->set_width(w);
  image.mutable_raw()->set_height(h);
  image.mutable_raw()->set_rgb(std::move(rgb));
  return image;
}

// ----- CaptionCache ---------------------------------------------------------------------------

TEST(CaptionCacheTest, EvictsLeastRecentlyUsed) {
  CaptionCache cache(2);
  cache.Put("a", "A");
  cache.Put("b", "B");
  EXPECT_EQ(cache.Get("a"), "A");  // a is now the most recent
  cache.Put("c", "C");             // evicts b
  EXPECT_EQ(cache.Get("b"), std::nullopt);
  EXPECT_EQ(cache.Get("a"), "A");
  EXPECT_EQ(cache.Get("c"), "C");
  EXPECT_EQ(cache.size(), 2u);
}

TEST(CaptionCacheTest, PutRefreshesExistingEntry) {
  CaptionCache cache(2);
  cache.Put("a", "A");
  cache.Put("b", "B");
  cache.Put("a", "A2");  // refresh, b is now the oldest
  cache.Put("c", "C");
  EXPECT_EQ(cache.Get("a"), "A2");
  EXPECT_EQ(cache.Get("b"), std::nullopt);
  EXPECT_EQ(cache.size(), 2u);
}

TEST(CaptionCacheTest, ZeroCapacityStoresNothing) {
  CaptionCache cache(0);
  cache.Put("a", "A");
  EXPECT_EQ(cache.Get("a"), std::nullopt);
  EXPECT_EQ(cache.size(), 0u);
}

TEST(CaptionCacheKeyTest, DependsOnPixelsSizeSettingsAndModel) {
  const Image a = Solid(2, 6, 1, 2, 3);
  Image same_bytes_other_shape = a;
  same_bytes_other_shape.width = 6;
  same_bytes_other_shape.height = 2;
  Image other_pixel = a;
  other_pixel.rgb[5] = 9;
  CaptionSettings settings;
  CaptionSettings beams = settings;
  beams.num_beams = 3;
  CaptionSettings penalty = settings;
  penalty.repetition_penalty = 1.0800000001;

  const std::string key = CaptionCacheKey(a, settings, "m1");
  EXPECT_EQ(key.size(), 64u);
  EXPECT_EQ(key, CaptionCacheKey(Solid(2, 6, 1, 2, 3), CaptionSettings(), "m1"));
  EXPECT_NE(key, CaptionCacheKey(same_bytes_other_shape, settings, "m1"));
  EXPECT_NE(key, CaptionCacheKey(other_pixel, settings, "m1"));
  EXPECT_NE(key, CaptionCacheKey(a, beams, "m1"));
  EXPECT_NE(key, CaptionCacheKey(a, penalty, "m1"));
  EXPECT_NE(key, CaptionCacheKey(a, settings, "m2"));
}

// ----- Image decoding -------------------------------------------------------------------------

TEST(ImageInputTest, ReadsPngAndJpegHeaders) {
  const Image image = Solid(37, 21, 200, 10, 30);
  absl::StatusOr<ImageHeader> png = ReadImageHeader(Encode(image, ".png"), "x");
  ASSERT_TRUE(png.ok()) << png.status();
  EXPECT_STREQ(png->format, "PNG");
  EXPECT_EQ(png->width, 37);
  EXPECT_EQ(png->height, 21);
  absl::StatusOr<ImageHeader> jpeg = ReadImageHeader(Encode(image, ".jpg"), "x");
  ASSERT_TRUE(jpeg.ok()) << jpeg.status();
  EXPECT_STREQ(jpeg->format, "JPEG");
  EXPECT_EQ(jpeg->width, 37);
  EXPECT_EQ(jpeg->height, 21);
}

TEST(ImageInputTest, PngDecodesToTheSameRgb) {
  Image image = Solid(5, 4, 0, 0, 0);
  for (size_t i = 0; i < image.rgb.size(); ++i) image.rgb[i] = static_cast<char>(i * 7);
  absl::StatusOr<Image> decoded = DecodeImage(EncodedProto(Encode(image, ".png")), {}, "images[0]");
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(decoded->width, 5);
  EXPECT_EQ(decoded->height, 4);
  EXPECT_EQ(decoded->rgb, image.rgb);  // lossless, and channels in RGB order
}

TEST(ImageInputTest, JpegDecodesToNearlyTheSameColour) {
  absl::StatusOr<Image> decoded =
      DecodeImage(EncodedProto(Encode(Solid(16, 16, 200, 40, 90), ".jpg")), {}, "images[0]");
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  ASSERT_EQ(decoded->rgb.size(), 16u * 16 * 3);
  EXPECT_NEAR(static_cast<unsigned char>(decoded->rgb[0]), 200, 6);
  EXPECT_NEAR(static_cast<unsigned char>(decoded->rgb[1]), 40, 6);
  EXPECT_NEAR(static_cast<unsigned char>(decoded->rgb[2]), 90, 6);
}

TEST(ImageInputTest, RejectsBadInputNamingTheField) {
  const std::string png = Encode(Solid(8, 8, 1, 2, 3), ".png");
  // A PNG whose IHDR claims 100000 x 100000: refused from the header, never decoded.
  std::string huge = png;
  for (int at : {16, 20}) {
    huge[at] = 0;
    huge[at + 1] = 0x01;
    huge[at + 2] = static_cast<char>(0x86);
    huge[at + 3] = static_cast<char>(0xA0);
  }
  std::string zero = png;
  for (int k = 16; k < 20; ++k) zero[k] = 0;
  std::string corrupt = png.substr(0, 40) + std::string(64, 'x');

  struct Case {
    v1::Image image;
    std::string message;
  };
  const std::vector<Case> cases = {
      {v1::Image(), "images[3] has neither encoded nor raw set"},
      {EncodedProto(""), "images[3].encoded is empty"},
      {EncodedProto("hello, not an image"), "not a PNG or JPEG"},
      {EncodedProto(png.substr(0, 16)), "without a readable IHDR"},
      {EncodedProto(std::string("\xFF\xD8\xFF\xE0\x00", 5)), "JPEG without a readable frame"},
      {EncodedProto(huge), "100000x100000, over the server's limit of 2048x2048"},
      {EncodedProto(zero), "must be positive"},
      {EncodedProto(corrupt), "cannot be decoded"},
      {RawProto(0, 4, ""), "images[3].raw is 0x4"},
      {RawProto(4096, 4, std::string(4096 * 4 * 3, '\0')), "over the server's limit"},
      {RawProto(4, 4, std::string(47, '\0')), "images[3].raw.rgb has 47 bytes, expected"},
  };
  for (const Case& c : cases) {
    absl::StatusOr<Image> decoded = DecodeImage(c.image, {}, "images[3]");
    ASSERT_FALSE(decoded.ok()) << c.message;
    EXPECT_EQ(decoded.status().code(), absl::StatusCode::kInvalidArgument) << decoded.status();
    EXPECT_THAT(decoded.status().message(), HasSubstr(c.message));
  }
  // Limits are configurable.
  absl::StatusOr<Image> small = DecodeImage(EncodedProto(png), ImageLimits{4, 4}, "images[0]");
  EXPECT_THAT(small.status().message(), HasSubstr("8x8, over the server's limit of 4x4"));
}

TEST(FakeCaptionerTest, CaptionIsTheMeanColour) {
  Image image = Solid(2, 1, 10, 20, 30);
  image.rgb[3] = 20;  // second pixel red = 20: mean 15
  EXPECT_EQ(FakeCaptioner::CaptionFor(image), "mean colour 15 20 30");
}

// ----- Batcher --------------------------------------------------------------------------------

class MockCaptioner : public Captioner {
 public:
  MOCK_METHOD(absl::StatusOr<std::vector<std::string>>, Caption,
              (const std::vector<const Image*>& images, const CaptionSettings& settings),
              (override));
  MOCK_METHOD(bool, SupportsTask, (absl::string_view task), (const, override));
  MOCK_METHOD(std::string, model_id, (), (const, override));
};

class BatcherTest : public ::testing::Test {
 protected:
  std::unique_ptr<Batcher> MakeBatcher(BatcherOptions options, std::shared_ptr<Captioner> c) {
    absl::StatusOr<CaptionMetrics> metrics = CaptionMetrics::Register(registry_);
    EXPECT_TRUE(metrics.ok()) << metrics.status();
    return std::make_unique<Batcher>(options, std::move(c), *metrics, &cache_);
  }
  static std::vector<CaptionJob> Jobs(std::vector<Image> images) {
    std::vector<CaptionJob> jobs;
    for (Image& image : images) jobs.push_back({std::move(image), ""});
    return jobs;
  }

  MetricsRegistry registry_;
  CaptionCache cache_{16};
};

TEST_F(BatcherTest, LoneImageWaitsMaxWaitThenRunsAlone) {
  auto fake = std::make_shared<FakeCaptioner>();
  auto batcher = MakeBatcher({16, absl::Milliseconds(150), 64}, fake);
  const absl::Time start = absl::Now();
  absl::StatusOr<std::vector<std::string>> out =
      batcher->Caption(Jobs({Solid(2, 2, 9, 8, 7)}), {}, absl::InfiniteFuture());
  const absl::Duration took = absl::Now() - start;
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_THAT(*out, ElementsAre("mean colour 9 8 7"));
  EXPECT_GE(took, absl::Milliseconds(140));
  EXPECT_LT(took, absl::Seconds(2));
  EXPECT_THAT(fake->batch_sizes(), ElementsAre(1));
}

TEST_F(BatcherTest, FullBatchDoesNotWaitForMaxWait) {
  auto fake = std::make_shared<FakeCaptioner>();
  auto batcher = MakeBatcher({4, absl::Seconds(10), 64}, fake);
  const absl::Time start = absl::Now();
  absl::StatusOr<std::vector<std::string>> out =
      batcher->Caption(Jobs({Solid(1, 1, 1, 1, 1), Solid(1, 1, 2, 2, 2), Solid(1, 1, 3, 3, 3),
                             Solid(1, 1, 4, 4, 4)}),
                       {}, absl::InfiniteFuture());
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_LT(absl::Now() - start, absl::Seconds(5));
  EXPECT_THAT(*out, ElementsAre("mean colour 1 1 1", "mean colour 2 2 2", "mean colour 3 3 3",
                                "mean colour 4 4 4"));
  EXPECT_THAT(fake->batch_sizes(), ElementsAre(4));
}

TEST_F(BatcherTest, LaterImagesJoinTheBatchOfTheFirstWithinMaxWait) {
  auto fake = std::make_shared<FakeCaptioner>();
  auto batcher = MakeBatcher({16, absl::Milliseconds(400), 64}, fake);
  std::thread first([&] {
    EXPECT_TRUE(batcher->Caption(Jobs({Solid(1, 1, 1, 1, 1)}), {}, absl::InfiniteFuture()).ok());
  });
  absl::SleepFor(absl::Milliseconds(50));
  const absl::Time second_start = absl::Now();
  EXPECT_TRUE(batcher->Caption(Jobs({Solid(1, 1, 2, 2, 2)}), {}, absl::InfiniteFuture()).ok());
  // Flushed 400 ms after the *first* image, i.e. well before 400 ms after the second.
  EXPECT_LT(absl::Now() - second_start, absl::Milliseconds(390));
  first.join();
  EXPECT_THAT(fake->batch_sizes(), ElementsAre(2));
}

TEST_F(BatcherTest, BatchesNeverMixSettings) {
  auto fake = std::make_shared<FakeCaptioner>();
  auto batcher = MakeBatcher({16, absl::Milliseconds(1), 64}, fake);
  fake->Pause();
  std::thread blocker([&] {
    EXPECT_TRUE(batcher->Caption(Jobs({Solid(1, 1, 0, 0, 0)}), {}, absl::InfiniteFuture()).ok());
  });
  ASSERT_TRUE(fake->WaitForCalls(1, absl::Seconds(10)));
  CaptionSettings a;
  a.task = "<CAPTION>";
  CaptionSettings b;
  b.num_beams = 3;
  std::vector<std::thread> threads;
  for (int i = 0; i < 6; ++i) {
    threads.emplace_back([&, i] {
      const CaptionSettings& s = i % 2 == 0 ? a : b;
      absl::StatusOr<std::vector<std::string>> out =
          batcher->Caption(Jobs({Solid(1, 1, i, i, i)}), s, absl::InfiniteFuture());
      ASSERT_TRUE(out.ok()) << out.status();
      EXPECT_EQ((*out)[0], absl::StrCat("mean colour ", i, " ", i, " ", i));
    });
  }
  while (batcher->queued_images() < 6) absl::SleepFor(absl::Milliseconds(1));
  fake->Resume();
  for (std::thread& t : threads) t.join();
  blocker.join();
  const std::vector<FakeCaptioner::Call> calls = fake->calls();
  ASSERT_EQ(calls.size(), 3u);
  EXPECT_EQ(calls[1].batch_size, 3);
  EXPECT_EQ(calls[2].batch_size, 3);
  EXPECT_NE(SettingsKey(calls[1].settings), SettingsKey(calls[2].settings));
  for (int k = 1; k < 3; ++k) {
    EXPECT_TRUE(SettingsKey(calls[k].settings) == SettingsKey(a) ||
                SettingsKey(calls[k].settings) == SettingsKey(b));
  }
}

TEST_F(BatcherTest, QueueFullIsResourceExhaustedAndNothingIsQueued) {
  auto fake = std::make_shared<FakeCaptioner>();
  auto batcher = MakeBatcher({1, absl::ZeroDuration(), 3}, fake);
  fake->Pause();
  std::thread running([&] {
    EXPECT_TRUE(batcher->Caption(Jobs({Solid(1, 1, 0, 0, 0)}), {}, absl::InfiniteFuture()).ok());
  });
  ASSERT_TRUE(fake->WaitForCalls(1, absl::Seconds(10)));
  std::thread queued([&] {
    EXPECT_TRUE(batcher
                    ->Caption(Jobs({Solid(1, 1, 1, 1, 1), Solid(1, 1, 2, 2, 2)}), {},
                              absl::InfiniteFuture())
                    .ok());
  });
  while (batcher->queued_images() < 2) absl::SleepFor(absl::Milliseconds(1));
  const absl::Time start = absl::Now();
  absl::StatusOr<std::vector<std::string>> refused = batcher->Caption(
      Jobs({Solid(1, 1, 3, 3, 3), Solid(1, 1, 4, 4, 4)}), {}, absl::InfiniteFuture());
  EXPECT_LT(absl::Now() - start, absl::Milliseconds(500));
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(refused.status().message(), HasSubstr("queue is full (2 of 3 images queued"));
  EXPECT_EQ(batcher->queued_images(), 2);
  fake->Resume();
  running.join();
  queued.join();
}

TEST_F(BatcherTest, ExpiredRequestLeavesTheQueue) {
  auto fake = std::make_shared<FakeCaptioner>();
  auto batcher = MakeBatcher({1, absl::ZeroDuration(), 8}, fake);
  fake->Pause();
  std::thread running([&] {
    EXPECT_TRUE(batcher->Caption(Jobs({Solid(1, 1, 0, 0, 0)}), {}, absl::InfiniteFuture()).ok());
  });
  ASSERT_TRUE(fake->WaitForCalls(1, absl::Seconds(10)));
  const absl::Time start = absl::Now();
  absl::StatusOr<std::vector<std::string>> late = batcher->Caption(
      Jobs({Solid(1, 1, 1, 1, 1), Solid(1, 1, 2, 2, 2)}), {}, start + absl::Milliseconds(100));
  EXPECT_EQ(late.status().code(), absl::StatusCode::kDeadlineExceeded) << late.status();
  EXPECT_THAT(late.status().message(), HasSubstr("2 of 2 images were not captioned"));
  EXPECT_LT(absl::Now() - start, absl::Seconds(2));
  EXPECT_EQ(batcher->queued_images(), 0);
  fake->Resume();
  running.join();
  batcher->Stop();
  EXPECT_THAT(fake->batch_sizes(), ElementsAre(1));  // the late images never ran
}

TEST_F(BatcherTest, CancelledCallLeavesTheQueue) {
  auto fake = std::make_shared<FakeCaptioner>();
  auto batcher = MakeBatcher({1, absl::ZeroDuration(), 8}, fake);
  fake->Pause();
  std::thread running([&] {
    EXPECT_TRUE(batcher->Caption(Jobs({Solid(1, 1, 0, 0, 0)}), {}, absl::InfiniteFuture()).ok());
  });
  ASSERT_TRUE(fake->WaitForCalls(1, absl::Seconds(10)));
  std::atomic<bool> cancel{false};
  std::thread canceller([&] {
    absl::SleepFor(absl::Milliseconds(100));
    cancel = true;
  });
  absl::StatusOr<std::vector<std::string>> out = batcher->Caption(
      Jobs({Solid(1, 1, 1, 1, 1)}), {}, absl::InfiniteFuture(), [&] { return cancel.load(); });
  EXPECT_EQ(out.status().code(), absl::StatusCode::kCancelled) << out.status();
  canceller.join();
  fake->Resume();
  running.join();
  batcher->Stop();
  EXPECT_THAT(fake->batch_sizes(), ElementsAre(1));
}

TEST_F(BatcherTest, CaptionerErrorsFailTheirBatchOnly) {
  auto mock = std::make_shared<MockCaptioner>();
  EXPECT_CALL(*mock, Caption(_, _))
      .WillOnce(Return(absl::ResourceExhaustedError("CUDA out of memory")))
      .WillOnce([](const std::vector<const Image*>&,
                   const CaptionSettings&) -> absl::StatusOr<std::vector<std::string>> {
        throw std::runtime_error("c10::Error: shape mismatch");
      })
      .WillOnce(Return(std::vector<std::string>{"one", "two"}))  // wrong count for 1 image
      .WillOnce(Return(std::vector<std::string>{"fine"}));
  auto batcher = MakeBatcher({1, absl::ZeroDuration(), 8}, mock);
  auto run = [&] {
    return batcher->Caption(Jobs({Solid(1, 1, 0, 0, 0)}), {}, absl::InfiniteFuture());
  };
  absl::StatusOr<std::vector<std::string>> oom = run();
  EXPECT_EQ(oom.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_THAT(oom.status().message(),
              HasSubstr("captioner failed on a batch of 1 images: CUDA out of memory"));
  absl::StatusOr<std::vector<std::string>> thrown = run();
  EXPECT_EQ(thrown.status().code(), absl::StatusCode::kInternal);
  EXPECT_THAT(thrown.status().message(), HasSubstr("captioner threw: c10::Error: shape mismatch"));
  absl::StatusOr<std::vector<std::string>> miscount = run();
  EXPECT_EQ(miscount.status().code(), absl::StatusCode::kInternal);
  EXPECT_THAT(miscount.status().message(), HasSubstr("returned 2 captions for 1 images"));
  absl::StatusOr<std::vector<std::string>> fine = run();
  ASSERT_TRUE(fine.ok()) << fine.status();
  EXPECT_THAT(*fine, ElementsAre("fine"));
}

TEST_F(BatcherTest, StopFinishesQueuedWorkThenRefuses) {
  auto fake = std::make_shared<FakeCaptioner>();
  auto batcher = MakeBatcher({1, absl::ZeroDuration(), 8}, fake);
  fake->Pause();
  std::vector<std::thread> threads;
  for (int i = 0; i < 3; ++i) {
    threads.emplace_back([&, i] {
      absl::StatusOr<std::vector<std::string>> out =
          batcher->Caption(Jobs({Solid(1, 1, i, i, i)}), {}, absl::InfiniteFuture());
      EXPECT_TRUE(out.ok()) << out.status();
    });
  }
  ASSERT_TRUE(fake->WaitForCalls(1, absl::Seconds(10)));
  while (batcher->queued_images() < 2) absl::SleepFor(absl::Milliseconds(1));
  std::thread stopper([&] { batcher->Stop(); });
  absl::SleepFor(absl::Milliseconds(50));
  fake->Resume();
  stopper.join();
  for (std::thread& t : threads) t.join();
  EXPECT_EQ(fake->images_captioned(), 3);
  EXPECT_EQ(
      batcher->Caption(Jobs({Solid(1, 1, 0, 0, 0)}), {}, absl::InfiniteFuture()).status().code(),
      absl::StatusCode::kUnavailable);
}

TEST_F(BatcherTest, CaptionsGoIntoTheCache) {
  auto fake = std::make_shared<FakeCaptioner>();
  auto batcher = MakeBatcher({4, absl::ZeroDuration(), 8}, fake);
  std::vector<CaptionJob> jobs;
  jobs.push_back({Solid(1, 1, 5, 6, 7), "key-1"});
  ASSERT_TRUE(batcher->Caption(std::move(jobs), {}, absl::InfiniteFuture()).ok());
  EXPECT_EQ(cache_.Get("key-1"), "mean colour 5 6 7");
}

}  // namespace
}  // namespace viper::captioner_service
