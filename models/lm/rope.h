// Rotary position embeddings as Hugging Face Llama/Mistral apply them: rotate-half convention,
// inv_freq = theta^(-2i/d), optionally rescaled by Llama-3's wavelength bands or linear scaling.
#pragma once

#include <torch/torch.h>

#include "models/formats/hf_config.h"

namespace viper::models {

class RotaryEmbedding {
 public:
  RotaryEmbedding() = default;
  explicit RotaryEmbedding(const LlamaConfig& config);

  // cos and sin for integer positions [B, T] -> each [B, T, head_dim], in float32.
  std::pair<torch::Tensor, torch::Tensor> CosSin(const torch::Tensor& positions) const;
  const torch::Tensor& inv_freq() const { return inv_freq_; }

 private:
  torch::Tensor inv_freq_;  // [head_dim / 2], float32, CPU
};

// x: [B, heads, T, head_dim]; cos/sin: [B, T, head_dim].
torch::Tensor ApplyRotary(const torch::Tensor& x, const torch::Tensor& cos, const torch::Tensor& sin);

}  // namespace viper::models
