// What the captioning service batches over: anything that turns decoded RGB images into
// captions (Florence-2 in production, a fake in tests).
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace viper::captioner_service {

struct Image {
  int width = 0;
  int height = 0;
  std::string rgb;  // width * height * 3 bytes, row-major RGB8
};

struct CaptionSettings {
  std::string task = "<DETAILED_CAPTION>";  // a Florence-2 task tag
  int max_new_tokens = 64;
  int num_beams = 1;
  double repetition_penalty = 1.08;
  int no_repeat_ngram_size = 3;
};

class Captioner {
 public:
  virtual ~Captioner() = default;
  // One caption per image, in order. Called from one thread at a time by the service.
  virtual absl::StatusOr<std::vector<std::string>> Caption(const std::vector<const Image*>& images,
                                                           const CaptionSettings& settings) = 0;
  // Per-image work the service runs on each request's own thread before the image joins a batch,
  // so it overlaps the batch worker instead of adding to it (Florence-2: the resize to the model's
  // input size). Called concurrently from many threads; the result must caption exactly as the
  // input would. Default: nothing to do.
  virtual Image PrepareForBatch(Image image) const { return image; }
  virtual bool SupportsTask(absl::string_view task) const = 0;
  // Identifies the model (folder + weights hash), so caches and clients can tell models apart.
  virtual std::string model_id() const = 0;
};

}  // namespace viper::captioner_service
