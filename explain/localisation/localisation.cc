#include "explain/localisation/localisation.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "opencv2/imgproc.hpp"

namespace viper::explain {
namespace {

absl::Status ValidateInputs(const cv::Mat& heatmap, const cv::Mat& rgb,
                            const LocaliseOptions& options) {
  if (heatmap.empty()) return absl::InvalidArgumentError("localise: heatmap is empty");
  if (rgb.empty()) return absl::InvalidArgumentError("localise: frame is empty");
  if (heatmap.type() != CV_32FC1) {
    return absl::InvalidArgumentError(absl::StrCat(
        "localise: heatmap type is ", cv::typeToString(heatmap.type()), ", expected CV_32FC1"));
  }
  if (rgb.type() != CV_8UC3) {
    return absl::InvalidArgumentError(absl::StrCat(
        "localise: frame type is ", cv::typeToString(rgb.type()), ", expected CV_8UC3"));
  }
  if (heatmap.size() != rgb.size()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "localise: heatmap size ", heatmap.cols, "x", heatmap.rows, " differs from the frame's ",
        rgb.cols, "x", rgb.rows, " (resize it with ResizeHeatmap)"));
  }
  cv::Point bad;
  if (!cv::checkRange(heatmap, /*quiet=*/true, &bad, -std::numeric_limits<double>::max(),
                      std::numeric_limits<double>::max())) {
    return absl::InvalidArgumentError(
        absl::StrCat("localise: heatmap has a non-finite value at (", bad.x, ", ", bad.y, ")"));
  }
  double min_value = 0;
  cv::Point min_at;
  cv::minMaxLoc(heatmap, &min_value, nullptr, &min_at);
  if (min_value < 0) {
    return absl::InvalidArgumentError(absl::StrCat("localise: heatmap has a negative value ",
                                                   min_value, " at (", min_at.x, ", ", min_at.y,
                                                   ")"));
  }
  if (options.num_regions < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("localise: num_regions is ", options.num_regions, ", must be >= 1"));
  }
  if (!(options.smooth_sigma >= 0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("localise: smooth_sigma is ", options.smooth_sigma, ", must be >= 0"));
  }
  if (!(options.foreground_quantile >= 0 && options.foreground_quantile <= 1)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "localise: foreground_quantile is ", options.foreground_quantile, ", must be in [0, 1]"));
  }
  if (!(options.seed_fraction >= 0 && options.seed_fraction <= 1)) {
    return absl::InvalidArgumentError(
        absl::StrCat("localise: seed_fraction is ", options.seed_fraction, ", must be in [0, 1]"));
  }
  if (!(options.background_fraction >= 0 && options.background_fraction < 1)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "localise: background_fraction is ", options.background_fraction, ", must be in [0, 1)"));
  }
  return absl::OkStatus();
}

// Value at quantile q of all pixels (nearest rank below).
float Quantile(const cv::Mat& values, double q) {
  std::vector<float> all;
  all.reserve(values.total());
  for (int y = 0; y < values.rows; ++y) {
    const float* row = values.ptr<float>(y);
    all.insert(all.end(), row, row + values.cols);
  }
  const size_t k = static_cast<size_t>(std::floor(q * static_cast<double>(all.size() - 1)));
  std::nth_element(all.begin(), all.begin() + static_cast<std::ptrdiff_t>(k), all.end());
  return all[k];
}

// Arg-max of a CV_32FC1 map where mask is non-zero (no mask: everywhere), first on ties.
cv::Point MaskedPeak(const cv::Mat& values, const cv::Mat& mask) {
  cv::Point best(-1, -1);
  float best_value = -std::numeric_limits<float>::infinity();
  for (int y = 0; y < values.rows; ++y) {
    const float* row = values.ptr<float>(y);
    const uint8_t* inside = mask.empty() ? nullptr : mask.ptr<uint8_t>(y);
    for (int x = 0; x < values.cols; ++x) {
      if (inside != nullptr && inside[x] == 0) continue;
      if (row[x] > best_value) {
        best_value = row[x];
        best = cv::Point(x, y);
      }
    }
  }
  return best;
}

double MaskedSum(const cv::Mat& values, const cv::Mat& mask) {
  double sum = 0;
  for (int y = 0; y < values.rows; ++y) {
    const float* row = values.ptr<float>(y);
    const uint8_t* inside = mask.ptr<uint8_t>(y);
    for (int x = 0; x < values.cols; ++x) {
      if (inside[x] != 0) sum += row[x];
    }
  }
  return sum;
}

// The frame as CV_8UC3 (gray and 4-channel frames converted); empty if it cannot be.
cv::Mat AsRgb8(const cv::Mat& rgb) {
  if (rgb.empty() || rgb.depth() != CV_8U) return {};
  cv::Mat out;
  switch (rgb.channels()) {
    case 3:
      return rgb.clone();
    case 1:
      cv::cvtColor(rgb, out, cv::COLOR_GRAY2RGB);
      return out;
    case 4:
      cv::cvtColor(rgb, out, cv::COLOR_RGBA2RGB);
      return out;
    default:
      return {};
  }
}

}  // namespace

absl::StatusOr<std::vector<Region>> LocaliseRegions(const cv::Mat& heatmap, const cv::Mat& rgb,
                                                    const LocaliseOptions& options) {
  if (absl::Status s = ValidateInputs(heatmap, rgb, options); !s.ok()) return s;
  const double total = cv::sum(heatmap)[0];
  if (total <= 0) return std::vector<Region>{};

  cv::Mat smoothed;
  if (options.smooth_sigma > 0) {
    cv::GaussianBlur(heatmap, smoothed, cv::Size(0, 0), options.smooth_sigma);
  } else {
    smoothed = heatmap.clone();
  }
  double smoothed_max = 0;
  cv::minMaxLoc(smoothed, nullptr, &smoothed_max);
  if (smoothed_max <= 0) return std::vector<Region>{};

  // Candidates strictly above the background level, so seeds and background never overlap.
  const double background_level = options.background_fraction * smoothed_max;
  const double candidate_level =
      std::max(static_cast<double>(Quantile(smoothed, options.foreground_quantile)), 0.0);
  const cv::Mat candidates = (smoothed >= candidate_level) & (smoothed > background_level);

  cv::Mat labels, stats, centroids;
  const int num_labels =
      cv::connectedComponentsWithStats(candidates, labels, stats, centroids, 8, CV_32S);
  std::vector<double> component_mass(static_cast<size_t>(num_labels), 0.0);
  std::vector<float> component_peak(static_cast<size_t>(num_labels), 0.0f);  // of `smoothed`
  for (int y = 0; y < labels.rows; ++y) {
    const int* label = labels.ptr<int>(y);
    const float* value = heatmap.ptr<float>(y);
    const float* smooth = smoothed.ptr<float>(y);
    for (int x = 0; x < labels.cols; ++x) {
      const auto c = static_cast<size_t>(label[x]);
      component_mass[c] += value[x];
      component_peak[c] = std::max(component_peak[c], smooth[x]);
    }
  }
  std::vector<int> kept;
  for (int c = 1; c < num_labels; ++c) {
    if (stats.at<int>(c, cv::CC_STAT_AREA) >= options.min_component_pixels) kept.push_back(c);
  }
  std::stable_sort(kept.begin(), kept.end(), [&](int a, int b) {
    return component_mass[static_cast<size_t>(a)] > component_mass[static_cast<size_t>(b)];
  });
  if (kept.size() > static_cast<size_t>(options.num_regions)) {
    kept.resize(static_cast<size_t>(options.num_regions));
  }
  if (kept.empty()) return std::vector<Region>{};

  // Markers: 1..k the kept components' seeds, k+1 sure background, 0 unknown (the watershed
  // decides). A seed is its component's core (relative to the component's own peak, so a weaker
  // instance gets one too), eroded once when that leaves something: a seed must not cross the
  // object's edge, since the watershed never takes seed pixels away. Dropped components stay
  // unknown and go to whichever side their colours join.
  const int k = static_cast<int>(kept.size());
  cv::Mat markers = cv::Mat::zeros(heatmap.size(), CV_32SC1);
  markers.setTo(k + 1, smoothed < background_level);
  std::vector<cv::Mat> components;
  components.reserve(kept.size());
  const cv::Mat kernel = cv::getStructuringElement(cv::MORPH_RECT, cv::Size(3, 3));
  for (int i = 0; i < k; ++i) {
    const int c = kept[static_cast<size_t>(i)];
    cv::Mat component = labels == c;
    cv::Mat core =
        component & (smoothed >= options.seed_fraction * component_peak[static_cast<size_t>(c)]);
    cv::Mat seed;
    cv::erode(core, seed, kernel);
    if (cv::countNonZero(seed) == 0) seed = core;
    markers.setTo(i + 1, seed);
    components.push_back(std::move(component));
  }
  cv::watershed(rgb, markers);

  // Watershed marks the frame's outermost pixels -1 too; give those back to the region next to
  // them so a region touching the frame edge reaches it. Inner boundary pixels stay out.
  cv::Mat boundary = cv::Mat::zeros(markers.size(), CV_8UC1);
  cv::rectangle(boundary, cv::Rect(0, 0, markers.cols, markers.rows), 255, 1);
  boundary &= markers == -1;
  std::vector<Region> regions;
  regions.reserve(kept.size());
  for (int i = 0; i < k; ++i) {
    Region region;
    region.mask = markers == (i + 1);
    if (cv::countNonZero(region.mask) == 0) {
      region.mask = components[static_cast<size_t>(i)].clone();
    } else {
      cv::Mat grown;
      cv::dilate(region.mask, grown, kernel);
      region.mask |= grown & boundary;
    }
    region.box = cv::boundingRect(region.mask);
    region.peak = MaskedPeak(heatmap, region.mask);
    region.mass = std::min(1.0, MaskedSum(heatmap, region.mask) / total);
    regions.push_back(std::move(region));
  }
  std::stable_sort(regions.begin(), regions.end(),
                   [](const Region& a, const Region& b) { return a.mass > b.mass; });
  return regions;
}

cv::Mat ResizeHeatmap(const cv::Mat& heatmap, cv::Size size) {
  if (heatmap.empty() || heatmap.channels() != 1 || size.width <= 0 || size.height <= 0) {
    return cv::Mat::zeros(std::max(size.height, 0), std::max(size.width, 0), CV_32FC1);
  }
  cv::Mat source;
  heatmap.convertTo(source, CV_32F);
  cv::Mat out;
  cv::resize(source, out, size, 0, 0, cv::INTER_LINEAR);
  double max_value = 0;
  cv::minMaxLoc(out, nullptr, &max_value);
  if (max_value > 0) out /= max_value;
  return out;
}

cv::Point HeatmapPeak(const cv::Mat& heatmap) {
  if (heatmap.empty() || heatmap.channels() != 1) return {-1, -1};
  cv::Mat values;
  heatmap.convertTo(values, CV_32F);
  return MaskedPeak(values, cv::Mat());
}

double BoxIoU(const cv::Rect& a, const cv::Rect& b) {
  if (a.width <= 0 || a.height <= 0 || b.width <= 0 || b.height <= 0) return 0;
  const cv::Rect overlap = a & b;
  const double inter = static_cast<double>(overlap.width) * overlap.height;
  const double area_a = static_cast<double>(a.width) * a.height;
  const double area_b = static_cast<double>(b.width) * b.height;
  return inter / (area_a + area_b - inter);
}

bool PointingHit(const cv::Mat& heatmap, const std::vector<cv::Rect>& boxes) {
  const cv::Point peak = HeatmapPeak(heatmap);
  if (peak.x < 0) return false;
  double max_value = 0;
  cv::minMaxLoc(heatmap, nullptr, &max_value);
  if (!(max_value > 0)) return false;
  return std::any_of(boxes.begin(), boxes.end(),
                     [&](const cv::Rect& box) { return box.contains(peak); });
}

cv::Mat OverlayHeatmap(const cv::Mat& rgb, const cv::Mat& heatmap, double alpha) {
  cv::Mat frame = AsRgb8(rgb);
  if (frame.empty() || heatmap.empty() || heatmap.channels() != 1) return frame;
  const cv::Mat scaled = ResizeHeatmap(heatmap, frame.size());  // [0, 1]
  cv::Mat gray;
  scaled.convertTo(gray, CV_8U, 255.0);
  cv::Mat colours;
  cv::applyColorMap(gray, colours, cv::COLORMAP_JET);  // BGR
  cv::cvtColor(colours, colours, cv::COLOR_BGR2RGB);
  alpha = std::clamp(std::isfinite(alpha) ? alpha : 0.5, 0.0, 1.0);
  // Per-pixel opacity grows with the heat, so cold areas keep the frame's own colours instead of a
  // uniform blue tint (people read the picture and the hot spots at once).
  cv::Mat out(frame.size(), CV_8UC3);
  for (int y = 0; y < frame.rows; ++y) {
    const auto* f = frame.ptr<cv::Vec3b>(y);
    const auto* c = colours.ptr<cv::Vec3b>(y);
    const float* h = scaled.ptr<float>(y);
    auto* o = out.ptr<cv::Vec3b>(y);
    for (int x = 0; x < frame.cols; ++x) {
      const double a = alpha * std::clamp(static_cast<double>(h[x]), 0.0, 1.0);
      for (int k = 0; k < 3; ++k)
        o[x][k] = cv::saturate_cast<uchar>((1 - a) * f[x][k] + a * c[x][k]);
    }
  }
  return out;
}

cv::Mat DrawRegions(const cv::Mat& rgb, const std::vector<Region>& regions,
                    const cv::Scalar& colour, int thickness) {
  cv::Mat out = AsRgb8(rgb);
  if (out.empty()) return out;
  thickness = std::max(thickness, 1);
  for (const Region& region : regions) {
    if (!region.mask.empty() && region.mask.size() == out.size() && region.mask.type() == CV_8UC1) {
      std::vector<std::vector<cv::Point>> contours;
      cv::findContours(region.mask.clone(), contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_SIMPLE);
      cv::drawContours(out, contours, -1, colour, std::max(1, thickness / 2), cv::LINE_AA);
    }
    if (region.box.width > 0 && region.box.height > 0) {
      cv::rectangle(out, region.box, colour, thickness);
    }
  }
  return out;
}

}  // namespace viper::explain
