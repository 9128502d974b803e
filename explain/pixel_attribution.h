// Concept -> pixels: integrated gradients of the captioner's teacher-forced log-probability of a
// caption span's tokens (the rest of the caption as decoder context) with respect to the
// normalised input pixels; the heatmap is |attribution| summed over channels. Also the plain
// image gradient of the action through the whole chain with the text made soft (the baseline).
#pragma once

#include <string>

#include "absl/status/statusor.h"
#include "agent/policy.h"
#include "captioner_service/florence/florence_captioner.h"
#include "explain/token_spans.h"
#include "explain/word_attribution.h"
#include "models/attribution/integrated_gradients.h"
#include "opencv2/core.hpp"

namespace viper::explain {

struct PixelAttribution {
  cv::Mat heatmap;  // CV_32FC1 at the model's input size, >= 0
  models::IgResult ig;
};

// The caption as the decoder reads it: [bos] plain tokens [eos], and each word's token range in
// that target (offset by the bos).
struct CaptionTarget {
  std::vector<int64_t> ids;
  std::vector<ByteSpan> word_spans;
  std::vector<TokenRange> word_tokens;
};
absl::StatusOr<CaptionTarget> MakeCaptionTarget(const captioner_service::FlorenceCaptioner& captioner,
                                                const std::string& caption);

// Errors: a span outside the caption or one without tokens (e.g. only blanks), an undecodable
// image. Baseline: zero normalised pixels (the dataset-mean image).
absl::StatusOr<PixelAttribution> AttributeCaptionSpanToPixels(
    captioner_service::FlorenceCaptioner& captioner, const captioner_service::Image& image, const std::string& task,
    const std::string& caption, ByteSpan span, const models::IgOptions& options);

// The "VLM agent" view without the text step: d log pi(chosen) / d pixels through captioner and
// policy, where each description word's embedding is scaled by the captioner's probability of
// that word given the image (teacher forced), so the action depends on the pixels differentiably.
// `decision.description` must be the caption. Heatmap = |gradient| summed over channels.
absl::StatusOr<cv::Mat> ActionPixelGradient(captioner_service::FlorenceCaptioner& captioner,
                                            const captioner_service::Image& image, const std::string& task,
                                            const agent::Policy& policy,
                                            const agent::Decision& decision, int chosen);

}  // namespace viper::explain
