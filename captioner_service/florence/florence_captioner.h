// Florence-2 as a Captioner: image processor -> task prompt -> encoder -> batched greedy/beam
// decoding with KV caches -> text. Loads a Hugging Face folder (config.json, model.safetensors,
// tokenizer.json, preprocessor_config.json): a real Florence-2 checkpoint or the project's
// trained tiny captioner, through the same code.
#pragma once

#include <memory>
#include <string>

#include "absl/container/flat_hash_map.h"
#include "captioner_service/captioner.h"
#include "captioner_service/florence/image_processor.h"
#include "models/florence2/florence2.h"
#include "models/tokenizers/tokenizer.h"

namespace viper::captioner_service {

// Florence-2's task tags and the text prompts its processor rewrites them to.
const absl::flat_hash_map<std::string, std::string>& FlorenceTaskPrompts();

class FlorenceCaptioner final : public Captioner {
 public:
  static absl::StatusOr<std::unique_ptr<FlorenceCaptioner>> Load(
      const std::string& folder, torch::Device device = torch::kCPU);

  absl::StatusOr<std::vector<std::string>> Caption(const std::vector<const Image*>& images,
                                                   const CaptionSettings& settings) override;
  // Resizes to the processor's input size (Pillow bicubic), which PreprocessImages then skips.
  Image PrepareForBatch(Image image) const override;
  bool SupportsTask(absl::string_view task) const override;
  std::string model_id() const override { return model_id_; }

  models::Florence2ModelImpl& model() { return *model_; }
  const models::Florence2ModelImpl& model() const { return *model_; }
  const models::Tokenizer& tokenizer() const { return *tokenizer_; }
  const ImageProcessorConfig& processor() const { return processor_; }
  // Encoder input ids of a task tag's prompt (with the tokenizer's special tokens).
  absl::StatusOr<std::vector<int32_t>> PromptIds(absl::string_view task) const;

 private:
  FlorenceCaptioner() = default;
  std::shared_ptr<models::Florence2ModelImpl> model_;
  std::unique_ptr<models::Tokenizer> tokenizer_;
  ImageProcessorConfig processor_;
  std::string model_id_;
  torch::Device device_ = torch::kCPU;
};

}  // namespace viper::captioner_service
