#include "captioner_service/florence/image_processor.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <cstdint>
#include <numeric>
#include <vector>

#include "captioner_service/florence/bicubic_resample.h"

namespace viper::captioner_service {
namespace {

TEST(BicubicResampleTest, ConstantImageStaysConstant) {
  std::vector<uint8_t> in(37 * 23 * 3, 200);
  for (auto [w, h] : {std::pair{96, 96}, std::pair{768, 768}, std::pair{5, 40}, std::pair{37, 9}}) {
    auto out = ResizeBicubicPil(in.data(), 37, 23, 3, w, h);
    ASSERT_EQ(out.size(), static_cast<size_t>(w) * h * 3);
    for (uint8_t v : out) ASSERT_EQ(v, 200) << w << "x" << h;
  }
}

// Pillow's BICUBIC halving a step edge: the kernel is widened to 8 taps (support 2 x scale 2), so
// [0, 0, 255, 255] reads weights Keys(-0.25, 0.25, 0.75, 1.25) = .8672, .8672, .2266, -.0703,
// normalised: 255 x .15625 / 1.890625 = 21.07 -> 21, and 255 - 21.07 -> 234. OpenCV's 4-tap
// INTER_CUBIC gives 0 and 255 here: the edge's neighbours get no weight.
TEST(BicubicResampleTest, HalvingAStepEdgeMatchesPillowsWidenedKernel) {
  const std::vector<uint8_t> row = {0, 0, 255, 255};
  auto out = ResizeBicubicPil(row.data(), 4, 1, 1, 2, 1);
  ASSERT_EQ(out.size(), 2u);
  EXPECT_EQ(out[0], 21);
  EXPECT_EQ(out[1], 234);
}

// Enlarging keeps Keys' a = -0.5 at unit width. Doubling [0, 255]: output 1 sits at source 0.75,
// 0.25 from pixel 0 and 0.75 from pixel 1 -> Keys .8672 and .2266, normalised 255 x .2071 = 52.8
// -> 53 (202 mirrored); outputs 0 and 3 overshoot (negative lobe) and clip to 0 and 255.
TEST(BicubicResampleTest, EnlargingUsesKeysCubicAtUnitWidth) {
  const std::vector<uint8_t> row = {0, 255};
  auto out = ResizeBicubicPil(row.data(), 2, 1, 1, 4, 1);
  EXPECT_EQ(out, (std::vector<uint8_t>{0, 53, 202, 255}));
}

// What the antialiasing is for: a 1-pixel dark line in a 300-pixel frame (a fork's tine) keeps its
// ink at 96 pixels wherever it falls. OpenCV's INTER_CUBIC gives 0, 253, 13, 0, 237, 47, 0, 209,
// 87, 0 for x = 100..109: the line vanishes or doubles depending on where it falls.
TEST(BicubicResampleTest, ThinLinesKeepTheirInkWhenShrinking) {
  const int in = 300, out = 96;
  for (int offset = 100; offset < 110; ++offset) {
    std::vector<uint8_t> img(in * 4, 255);
    for (int y = 0; y < 4; ++y) img[y * in + offset] = 0;
    auto small = ResizeBicubicPil(img.data(), in, 4, 1, out, 4);
    double ink = 0;
    for (int x = 0; x < out; ++x) ink += 255 - small[x];
    const double expected = 255.0 * out / in;  // 81.6
    // Clipping the kernel's negative lobes at white adds ~10 (91 measured).
    EXPECT_NEAR(ink, expected, 0.2 * expected) << "line at x = " << offset;
  }
}

TEST(BicubicResampleTest, RejectsEmptySizes) {
  const std::vector<uint8_t> px(3, 0);
  EXPECT_THROW(ResizeBicubicPil(px.data(), 1, 1, 3, 0, 4), std::invalid_argument);
  EXPECT_THROW(ResizeBicubicPil(px.data(), 0, 1, 3, 4, 4), std::invalid_argument);
}

TEST(ImageProcessorTest, ResizesNormalisesAndPutsChannelsFirst) {
  Image img;
  img.width = 300;
  img.height = 200;
  img.rgb.assign(300 * 200 * 3, 0);
  for (size_t i = 0; i < img.rgb.size(); i += 3) img.rgb[i] = static_cast<char>(255);  // pure red
  ImageProcessorConfig config;
  config.height = config.width = 96;
  auto px = PreprocessImages({&img}, config);
  ASSERT_TRUE(px.ok()) << px.status();
  ASSERT_EQ(px->sizes(), (std::vector<int64_t>{1, 3, 96, 96}));
  EXPECT_NEAR((*px)[0][0][10][10].item<float>(), (1.0f - 0.485f) / 0.229f, 1e-5);
  EXPECT_NEAR((*px)[0][1][10][10].item<float>(), (0.0f - 0.456f) / 0.224f, 1e-5);
  EXPECT_NEAR((*px)[0][2][95][95].item<float>(), (0.0f - 0.406f) / 0.225f, 1e-5);
}

TEST(ImageProcessorTest, EveryPixelIsNormalisedPerChannelIntoAnyLayoutOfOutput) {
  Image img;
  img.width = img.height = 32;
  for (int i = 0; i < 32 * 32 * 3; ++i) img.rgb.push_back(static_cast<char>((i * 37 + i / 7) % 256));
  ImageProcessorConfig config;
  config.height = config.width = 32;
  auto px = PreprocessImages({&img, &img}, config);
  ASSERT_TRUE(px.ok()) << px.status();
  // The formula on the HWC bytes, channels moved first.
  auto bytes = torch::from_blob(img.rgb.data(), {32, 32, 3}, torch::kUInt8).to(torch::kFloat32).div(255.0f);
  auto expected = ((bytes - torch::tensor({0.485f, 0.456f, 0.406f})) / torch::tensor({0.229f, 0.224f, 0.225f}))
                      .permute({2, 0, 1});
  EXPECT_TRUE(torch::allclose((*px)[1], expected, 1e-6, 1e-6));
  // A strided view as the output (every other element of a larger tensor) gets the same values.
  auto storage = torch::zeros({2, 3, 32, 32, 2});
  ASSERT_TRUE(PreprocessImagesInto({&img, &img}, config, storage.select(4, 1)).ok());
  EXPECT_TRUE(torch::equal(storage.select(4, 1), *px));
  EXPECT_EQ(storage.select(4, 0).abs().sum().item<float>(), 0.0f);
}

TEST(ImageProcessorTest, ResizesToANonSquareInput) {
  Image img;
  img.width = img.height = 60;
  for (int i = 0; i < 60 * 60 * 3; ++i) img.rgb.push_back(static_cast<char>((i * 13) % 256));
  ImageProcessorConfig config;
  config.width = 40;
  config.height = 24;
  auto px = PreprocessImages({&img}, config);
  ASSERT_TRUE(px.ok()) << px.status();
  ASSERT_EQ(px->sizes(), (std::vector<int64_t>{1, 3, 24, 40}));
  // The same bytes as the resampler's, normalised.
  const std::vector<uint8_t> resized =
      ResizeBicubicPil(reinterpret_cast<const uint8_t*>(img.rgb.data()), 60, 60, 3, 40, 24);
  const float expected = (resized[(5 * 40 + 33) * 3 + 1] / 255.0f - 0.456f) / 0.224f;
  EXPECT_FLOAT_EQ((*px)[0][1][5][33].item<float>(), expected);
  // An output of the other orientation is refused, naming both sizes.
  auto wrong = torch::empty({1, 3, 40, 24});
  const absl::Status s = PreprocessImagesInto({&img}, config, wrong);
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.message().find("40x24 (width x height)"), std::string::npos) << s;
}

TEST(ImageProcessorConfigTest, WritesAndReadsWidthAndHeight) {
  const std::string dir = (std::filesystem::temp_directory_path() / "viper_processor_config_test").string();
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  ImageProcessorConfig config;
  config.width = 128;
  config.height = 80;
  ASSERT_TRUE(WriteImageProcessorConfig(config, dir).ok());
  auto read = LoadImageProcessorConfig(dir);
  ASSERT_TRUE(read.ok()) << read.status();
  EXPECT_EQ(read->width, 128);
  EXPECT_EQ(read->height, 80);
  auto write_json = [&](const std::string& text) { std::ofstream(dir + "/preprocessor_config.json") << text; };
  write_json(R"({"size": 384})");
  read = LoadImageProcessorConfig(dir);
  ASSERT_TRUE(read.ok()) << read.status();
  EXPECT_EQ(read->width, 384);
  EXPECT_EQ(read->height, 384);
  write_json(R"({"size": {"height": 80, "width": "wide"}})");
  read = LoadImageProcessorConfig(dir);
  ASSERT_FALSE(read.ok());
  EXPECT_NE(read.status().message().find("'size'"), std::string::npos) << read.status();
  write_json(R"({"size": {"height": 80, "width": 5000}})");
  read = LoadImageProcessorConfig(dir);
  ASSERT_FALSE(read.ok());
  EXPECT_NE(read.status().message().find("5000x80"), std::string::npos) << read.status();
  std::filesystem::remove_all(dir);
}

TEST(ImageProcessorTest, RejectsAnImageWhoseBytesDoNotMatchItsSize) {
  Image img;
  img.width = 10;
  img.height = 10;
  img.rgb.assign(10, 0);
  ImageProcessorConfig config;
  config.height = config.width = 32;
  auto px = PreprocessImages({&img}, config);
  ASSERT_FALSE(px.ok());
  EXPECT_NE(px.status().message().find("not RGB8"), std::string::npos) << px.status();
}

}  // namespace
}  // namespace viper::captioner_service
