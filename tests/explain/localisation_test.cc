#include "explain/localisation/localisation.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <vector>

#include "opencv2/imgproc.hpp"

namespace viper::explain {
namespace {

constexpr int kSize = 300;
const cv::Rect kRed(40, 60, 90, 80);     // centre (85, 100)
const cv::Rect kBlue(180, 170, 80, 90);  // centre (220, 215)

cv::Point Centre(const cv::Rect& r) { return {r.x + r.width / 2, r.y + r.height / 2}; }

// A gray frame with a red and a blue rectangle and mild sensor noise (fixed seed).
cv::Mat MakeFrame() {
  cv::Mat frame(kSize, kSize, CV_8UC3, cv::Scalar(128, 128, 128));
  cv::rectangle(frame, kRed, cv::Scalar(200, 40, 40), cv::FILLED);
  cv::rectangle(frame, kBlue, cv::Scalar(40, 60, 200), cv::FILLED);
  cv::Mat noise(frame.size(), CV_16SC3);
  cv::RNG rng(7);
  rng.fill(noise, cv::RNG::NORMAL, 0, 3);
  cv::Mat noisy;
  frame.convertTo(noisy, CV_16SC3);
  noisy += noise;
  noisy.convertTo(frame, CV_8UC3);  // saturates
  return frame;
}

// Adds amplitude * exp(-|p - centre|^2 / (2 sigma^2)) to heatmap (CV_32FC1).
void AddBlob(cv::Mat& heatmap, cv::Point2d centre, double sigma, double amplitude) {
  for (int y = 0; y < heatmap.rows; ++y) {
    for (int x = 0; x < heatmap.cols; ++x) {
      const double d2 = (x - centre.x) * (x - centre.x) + (y - centre.y) * (y - centre.y);
      heatmap.at<float>(y, x) +=
          static_cast<float>(amplitude * std::exp(-d2 / (2 * sigma * sigma)));
    }
  }
}

cv::Mat ZeroHeatmap() { return cv::Mat::zeros(kSize, kSize, CV_32FC1); }

void ExpectWellFormed(const Region& region, const cv::Mat& heatmap) {
  ASSERT_EQ(region.mask.type(), CV_8UC1);
  ASSERT_EQ(region.mask.size(), heatmap.size());
  EXPECT_EQ(region.box, cv::boundingRect(region.mask));
  ASSERT_TRUE(region.box.contains(region.peak));
  EXPECT_EQ(region.mask.at<uint8_t>(region.peak), 255);
  EXPECT_GT(region.mass, 0);
  EXPECT_LE(region.mass, 1);
}

TEST(LocaliseRegionsTest, OneBlobGivesTheObjectsBox) {
  const cv::Mat frame = MakeFrame();
  cv::Mat heatmap = ZeroHeatmap();
  AddBlob(heatmap, Centre(kRed) + cv::Point(4, -3), 28, 1.0);  // a little off-centre
  auto regions = LocaliseRegions(heatmap, frame, {});
  ASSERT_TRUE(regions.ok()) << regions.status();
  ASSERT_EQ(regions->size(), 1u);
  const Region& region = regions->front();
  ExpectWellFormed(region, heatmap);
  EXPECT_GE(BoxIoU(region.box, kRed), 0.7) << region.box;
  EXPECT_EQ(region.peak, HeatmapPeak(heatmap));
  EXPECT_TRUE(PointingHit(heatmap, {kRed}));
  EXPECT_FALSE(PointingHit(heatmap, {kBlue}));
}

TEST(LocaliseRegionsTest, TwoBlobsGiveBothBoxesOrderedByMass) {
  const cv::Mat frame = MakeFrame();
  cv::Mat heatmap = ZeroHeatmap();
  // The weaker blob (half as strong) is on the top-left object, so ordering by mass differs
  // from the components' label order.
  AddBlob(heatmap, Centre(kRed), 28, 0.5);
  AddBlob(heatmap, Centre(kBlue), 28, 1.0);
  LocaliseOptions options;
  options.num_regions = 2;
  auto regions = LocaliseRegions(heatmap, frame, options);
  ASSERT_TRUE(regions.ok()) << regions.status();
  ASSERT_EQ(regions->size(), 2u);
  for (const Region& region : *regions) ExpectWellFormed(region, heatmap);
  EXPECT_GE(BoxIoU((*regions)[0].box, kBlue), 0.7) << (*regions)[0].box;
  EXPECT_GE(BoxIoU((*regions)[1].box, kRed), 0.7) << (*regions)[1].box;
  EXPECT_GT((*regions)[0].mass, (*regions)[1].mass);
  EXPECT_LE((*regions)[0].mass + (*regions)[1].mass, 1.0 + 1e-9);
  EXPECT_EQ(cv::countNonZero((*regions)[0].mask & (*regions)[1].mask), 0);

  // num_regions = 1 keeps only the strongest.
  auto one = LocaliseRegions(heatmap, frame, {});
  ASSERT_TRUE(one.ok()) << one.status();
  ASSERT_EQ(one->size(), 1u);
  EXPECT_GE(BoxIoU(one->front().box, kBlue), 0.7);
}

TEST(LocaliseRegionsTest, WatershedSnapsToTheObjectsEdge) {
  const cv::Mat frame = MakeFrame();
  cv::Mat heatmap = ZeroHeatmap();
  AddBlob(heatmap, Centre(kRed), 40, 1.0);  // spreads well past the object
  // What thresholding alone gives (the CAM convention: 20% of the max).
  const cv::Rect thresholded = cv::boundingRect(heatmap >= 0.2f);
  ASSERT_TRUE((thresholded & kRed) == kRed) << "blob must be larger than the object";
  const double thresholded_iou = BoxIoU(thresholded, kRed);

  auto regions = LocaliseRegions(heatmap, frame, {});
  ASSERT_TRUE(regions.ok()) << regions.status();
  ASSERT_EQ(regions->size(), 1u);
  const double refined_iou = BoxIoU(regions->front().box, kRed);
  EXPECT_GT(refined_iou, thresholded_iou + 0.1) << regions->front().box << " vs " << thresholded;
  EXPECT_GE(refined_iou, 0.9) << regions->front().box;
  // The mask follows the object: almost all of it lies inside the red rectangle.
  const cv::Mat& mask = regions->front().mask;
  EXPECT_GE(cv::countNonZero(mask(kRed)), 0.95 * cv::countNonZero(mask));
}

TEST(LocaliseRegionsTest, AllZeroHeatmapGivesNoRegions) {
  auto regions = LocaliseRegions(ZeroHeatmap(), MakeFrame(), {});
  ASSERT_TRUE(regions.ok()) << regions.status();
  EXPECT_TRUE(regions->empty());
}

void ExpectInvalid(const absl::StatusOr<std::vector<Region>>& result, const std::string& word) {
  ASSERT_FALSE(result.ok());
  EXPECT_EQ(result.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(result.status().message().find(word), std::string::npos) << result.status();
}

TEST(LocaliseRegionsTest, RejectsBadInputs) {
  const cv::Mat frame = MakeFrame();
  cv::Mat heatmap = ZeroHeatmap();
  AddBlob(heatmap, Centre(kRed), 20, 1.0);

  ExpectInvalid(LocaliseRegions(cv::Mat(), frame, {}), "empty");
  ExpectInvalid(LocaliseRegions(heatmap, cv::Mat(), {}), "empty");
  ExpectInvalid(LocaliseRegions(cv::Mat::zeros(150, 150, CV_32FC1), frame, {}), "size");

  cv::Mat with_nan = heatmap.clone();
  with_nan.at<float>(10, 20) = std::numeric_limits<float>::quiet_NaN();
  ExpectInvalid(LocaliseRegions(with_nan, frame, {}), "non-finite");
  cv::Mat with_inf = heatmap.clone();
  with_inf.at<float>(5, 5) = std::numeric_limits<float>::infinity();
  ExpectInvalid(LocaliseRegions(with_inf, frame, {}), "non-finite");
  cv::Mat negative = heatmap.clone();
  negative.at<float>(5, 5) = -1;
  ExpectInvalid(LocaliseRegions(negative, frame, {}), "negative");

  cv::Mat as_bytes;
  heatmap.convertTo(as_bytes, CV_8UC1, 255);
  ExpectInvalid(LocaliseRegions(as_bytes, frame, {}), "heatmap type");
  cv::Mat gray;
  cv::cvtColor(frame, gray, cv::COLOR_RGB2GRAY);
  ExpectInvalid(LocaliseRegions(heatmap, gray, {}), "frame type");

  LocaliseOptions none;
  none.num_regions = 0;
  ExpectInvalid(LocaliseRegions(heatmap, frame, none), "num_regions");
  LocaliseOptions bad_quantile;
  bad_quantile.foreground_quantile = 1.5;
  ExpectInvalid(LocaliseRegions(heatmap, frame, bad_quantile), "foreground_quantile");
  LocaliseOptions bad_seed;
  bad_seed.seed_fraction = -0.1;
  ExpectInvalid(LocaliseRegions(heatmap, frame, bad_seed), "seed_fraction");
}

TEST(BoxIoUTest, KnownValues) {
  const cv::Rect a(0, 0, 10, 10);
  EXPECT_DOUBLE_EQ(BoxIoU(a, a), 1.0);
  EXPECT_DOUBLE_EQ(BoxIoU(a, cv::Rect(20, 20, 10, 10)), 0.0);
  EXPECT_DOUBLE_EQ(BoxIoU(a, cv::Rect(10, 0, 10, 10)), 0.0);        // touching edges
  EXPECT_DOUBLE_EQ(BoxIoU(a, cv::Rect(5, 0, 10, 10)), 50.0 / 150);  // half of each overlaps
  EXPECT_DOUBLE_EQ(BoxIoU(a, cv::Rect(0, 0, 10, 5)), 0.5);          // half of a, inside it
  EXPECT_DOUBLE_EQ(BoxIoU(a, cv::Rect()), 0.0);
  EXPECT_DOUBLE_EQ(BoxIoU(cv::Rect(3, 3, 0, 5), cv::Rect(3, 3, 0, 5)), 0.0);
}

TEST(ResizeHeatmapTest, ResizesAndScalesToMaxOne) {
  cv::Mat grid = cv::Mat::zeros(10, 10, CV_32FC1);
  grid.at<float>(3, 4) = 3.0f;
  grid.at<float>(7, 7) = 1.5f;
  const cv::Mat resized = ResizeHeatmap(grid, cv::Size(kSize, kSize));
  ASSERT_EQ(resized.type(), CV_32FC1);
  ASSERT_EQ(resized.size(), cv::Size(kSize, kSize));
  double min_value = 0, max_value = 0;
  cv::minMaxLoc(resized, &min_value, &max_value);
  EXPECT_FLOAT_EQ(max_value, 1.0);
  EXPECT_GE(min_value, 0.0);
  // The peak stays where the coarse peak was (cell (4, 3) covers x in [120, 150), y in [90, 120)).
  EXPECT_TRUE(cv::Rect(120, 90, 30, 30).contains(HeatmapPeak(resized))) << HeatmapPeak(resized);

  const cv::Mat zeros = ResizeHeatmap(cv::Mat::zeros(10, 10, CV_32FC1), cv::Size(40, 30));
  ASSERT_EQ(zeros.size(), cv::Size(40, 30));
  EXPECT_EQ(cv::countNonZero(zeros), 0);
}

TEST(HeatmapPeakTest, FirstArgMaxOnTies) {
  cv::Mat heatmap = cv::Mat::zeros(5, 6, CV_32FC1);
  heatmap.at<float>(3, 1) = 2;
  heatmap.at<float>(1, 4) = 2;  // earlier in row-major order
  heatmap.at<float>(4, 5) = 1;
  EXPECT_EQ(HeatmapPeak(heatmap), cv::Point(4, 1));
  EXPECT_EQ(HeatmapPeak(cv::Mat()), cv::Point(-1, -1));
}

TEST(PointingHitTest, PeakInsideAnyBox) {
  cv::Mat heatmap = cv::Mat::zeros(50, 50, CV_32FC1);
  heatmap.at<float>(20, 30) = 1;  // peak (30, 20)
  EXPECT_TRUE(PointingHit(heatmap, {cv::Rect(0, 0, 5, 5), cv::Rect(25, 15, 10, 10)}));
  EXPECT_FALSE(PointingHit(heatmap, {cv::Rect(0, 0, 5, 5)}));
  EXPECT_FALSE(PointingHit(heatmap, {cv::Rect(20, 10, 10, 10)}));  // right edge is exclusive
  EXPECT_FALSE(PointingHit(heatmap, {}));
  // All-zero points nowhere, even at a box covering the origin.
  EXPECT_FALSE(PointingHit(cv::Mat::zeros(50, 50, CV_32FC1), {cv::Rect(0, 0, 50, 50)}));
}

TEST(OverlayHeatmapTest, SizeTypeAndBlend) {
  const cv::Mat frame = MakeFrame();
  cv::Mat coarse = cv::Mat::zeros(10, 10, CV_32FC1);
  coarse.at<float>(5, 5) = 1;
  const cv::Mat overlay = OverlayHeatmap(frame, coarse, 0.5);
  ASSERT_EQ(overlay.type(), CV_8UC3);
  ASSERT_EQ(overlay.size(), frame.size());
  EXPECT_GT(cv::norm(overlay, frame, cv::NORM_L1), 0);
  EXPECT_EQ(cv::norm(OverlayHeatmap(frame, coarse, 0.0), frame, cv::NORM_INF), 0);
  // Opacity follows the heat: cold pixels keep the frame's colour, the hottest take jet's red.
  const cv::Mat full = OverlayHeatmap(frame, coarse, 1.0);
  EXPECT_EQ(full.at<cv::Vec3b>(0, 0), frame.at<cv::Vec3b>(0, 0));
  const cv::Vec3b hot =
      full.at<cv::Vec3b>(frame.rows / 2 + frame.rows / 20, frame.cols / 2 + frame.cols / 20);
  EXPECT_GT(hot[0], hot[2]);  // RGB: more red than blue
  EXPECT_TRUE(OverlayHeatmap(cv::Mat(), coarse).empty());
}

TEST(DrawRegionsTest, DrawsBoxInColourOnACopy) {
  const cv::Mat frame = MakeFrame();
  const cv::Mat original = frame.clone();
  Region region;
  region.mask = cv::Mat::zeros(frame.size(), CV_8UC1);
  region.mask(kRed).setTo(255);
  region.box = kRed;
  const cv::Scalar green(0, 255, 0);
  const cv::Mat drawn = DrawRegions(frame, {region}, green, 2);
  ASSERT_EQ(drawn.type(), CV_8UC3);
  ASSERT_EQ(drawn.size(), frame.size());
  EXPECT_EQ(drawn.at<cv::Vec3b>(kRed.y, kRed.x + kRed.width / 2), cv::Vec3b(0, 255, 0));
  EXPECT_EQ(drawn.at<cv::Vec3b>(kRed.y + kRed.height / 2, kRed.x), cv::Vec3b(0, 255, 0));
  EXPECT_EQ(drawn.at<cv::Vec3b>(5, 5), frame.at<cv::Vec3b>(5, 5));  // away from the box
  EXPECT_EQ(cv::norm(frame, original, cv::NORM_INF), 0);            // input untouched
}

}  // namespace
}  // namespace viper::explain
