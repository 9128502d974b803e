// Turns a concept's attribution heatmap over a frame into regions (VIPER, explainability): the
// top-n connected components of the thresholded, smoothed heatmap seed OpenCV's watershed on the
// frame, so each region's boundary follows the object's edges rather than the blurry heatmap,
// and each region's bounding box can be scored against the renderer's true boxes (IoU, pointing
// game). Also the pictures a person looks at: heatmap overlays and drawn regions.
#pragma once

#include <vector>

#include "absl/status/statusor.h"
#include "explain/localisation/explanation.h"
#include "opencv2/core.hpp"

namespace viper::explain {

struct LocaliseOptions {
  int num_regions = 1;        // n: components kept as markers (instances of the concept named)
  double smooth_sigma = 2.0;  // Gaussian blur of the heatmap (frame pixels) before thresholding;
                              // 0 = none. Joins IG's speckle into blobs.
  // Pixels at or above this quantile of the smoothed heatmap (and above the background level)
  // are candidate foreground; its connected components, ranked by heatmap mass, are the instances.
  double foreground_quantile = 0.90;
  // A kept component's watershed seed is its core: pixels at or above this fraction of the
  // component's own peak (so a weaker instance gets a seed too). The watershed never takes seed
  // pixels away, so the seed must stay inside the object even when the blob spreads past it.
  double seed_fraction = 0.85;
  // Smoothed pixels below this fraction of the max are sure background. Low, so that the
  // background stays outside the object (whose corners a blob fitting the object barely covers)
  // and the watershed finds the edge in the unknown band between seed and background.
  double background_fraction = 0.05;
  int min_component_pixels = 4;  // smaller components are noise, never seeds
};

// heatmap: CV_32FC1, non-negative and finite; rgb: the frame, CV_8UC3 (RGB) of the same size
// (resize the heatmap first, see ResizeHeatmap). Returns up to num_regions regions ordered by
// heatmap mass, largest first; an all-zero heatmap gives none. InvalidArgument naming the problem
// for empty inputs, a size mismatch, wrong types, non-finite or negative values, bad options.
absl::StatusOr<std::vector<Region>> LocaliseRegions(const cv::Mat& heatmap, const cv::Mat& rgb,
                                                    const LocaliseOptions& options = {});

// Bilinear resize of a single-channel heatmap to `size`, as CV_32FC1 scaled so its max is 1 (an
// all-zero or empty heatmap gives zeros), e.g. a patch-grid attribution to the frame.
cv::Mat ResizeHeatmap(const cv::Mat& heatmap, cv::Size size);

// Arg-max of a single-channel heatmap, the first in row-major order on ties; (-1, -1) when empty.
cv::Point HeatmapPeak(const cv::Mat& heatmap);

// Intersection over union; 0 when either box is empty.
double BoxIoU(const cv::Rect& a, const cv::Rect& b);

// Pointing game: the heatmap's peak lies inside any of `boxes`. An empty or all-zero heatmap
// points nowhere (false).
bool PointingHit(const cv::Mat& heatmap, const std::vector<cv::Rect>& boxes);

// For people: the frame (CV_8UC3 RGB; gray or RGBA are converted) blended with a jet colormap of
// the heatmap (resized to the frame if needed); a pixel's colormap weight is alpha * heat,
// so cold areas show the frame unchanged. RGB
// CV_8UC3 (a copy of the frame when the heatmap is empty); empty when the frame is empty or of
// another type.
cv::Mat OverlayHeatmap(const cv::Mat& rgb, const cv::Mat& heatmap, double alpha = 0.5);

// A copy of the frame with each region's box (`thickness`) and mask outline drawn in `colour`
// (RGB, as the frame). Same frame types as OverlayHeatmap.
cv::Mat DrawRegions(const cv::Mat& rgb, const std::vector<Region>& regions,
                    const cv::Scalar& colour, int thickness = 2);

}  // namespace viper::explain
