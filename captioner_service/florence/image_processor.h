// Florence-2's image processor: resize to the model's input size with Pillow's bicubic (as
// Hugging Face's processor does; antialiased when shrinking, see bicubic_resample.h), no crop, x 1/255, ImageNet mean/std normalisation, channels first.
#pragma once

#include <vector>

#include <torch/torch.h>

#include "absl/status/statusor.h"
#include "captioner_service/captioner.h"

namespace viper::captioner_service {

struct ImageProcessorConfig {
  // The model's input (Florence-2: 768 x 768). Frames are resized to it whatever their aspect.
  int height = 768;
  int width = 768;
  std::array<float, 3> mean = {0.485f, 0.456f, 0.406f};
  std::array<float, 3> std = {0.229f, 0.224f, 0.225f};
};

// Reads `preprocessor_config.json` (size / crop_size as an integer or {height, width}, image_mean,
// image_std) from a model folder;
// defaults when the file is absent. Errors name the file and field.
absl::StatusOr<ImageProcessorConfig> LoadImageProcessorConfig(const std::string& folder);
absl::Status WriteImageProcessorConfig(const ImageProcessorConfig& config, const std::string& folder);

// [B, 3, height, width] float32 pixels for B decoded RGB images.
absl::StatusOr<torch::Tensor> PreprocessImages(const std::vector<const Image*>& images,
                                               const ImageProcessorConfig& config);
// The same into `out` ([B, 3, height, width] float32, e.g. a slice of a larger batch), so that
// threads can fill parts of one tensor without a copy.
absl::Status PreprocessImagesInto(const std::vector<const Image*>& images, const ImageProcessorConfig& config,
                                  torch::Tensor out);

}  // namespace viper::captioner_service
