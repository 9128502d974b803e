// LoRA (Hu et al.) with PEFT's semantics: y = W x + s * B(A(dropout(x))), s = alpha / r (or
// alpha / sqrt(r) with rsLoRA); A kaiming-uniform(a = sqrt 5), B zeros; the base weight is frozen.
// Merging folds s*B*A into W for acting; unmerging restores W.
#pragma once

#include <string>
#include <vector>

#include <torch/torch.h>

namespace viper::models {

struct LoraOptions {
  int r = 32;
  double alpha = 16;
  double dropout = 0.05;
  bool use_rslora = false;
  std::vector<std::string> target_modules = {"q_proj", "k_proj", "v_proj", "o_proj"};

  double scaling() const;
  bool Targets(const std::string& module_name) const;
};

class LoraLinearImpl : public torch::nn::Module {
 public:
  // `weight` [out, in] is the frozen base weight (no bias: Llama/Mistral projections have none).
  explicit LoraLinearImpl(torch::Tensor weight);

  // Adds trainable A [r, in] and B [out, r] (B zero, so the output is unchanged at first).
  void EnableLora(const LoraOptions& options);
  bool has_lora() const { return lora_A_.defined(); }
  torch::Tensor forward(const torch::Tensor& x);

  void Merge();
  void Unmerge();
  bool merged() const { return merged_; }

  // Tensor handles share storage: in-place updates through them reach the layer.
  const torch::Tensor& weight() const { return weight_; }
  const torch::Tensor& lora_A() const { return lora_A_; }
  const torch::Tensor& lora_B() const { return lora_B_; }
  double scaling() const { return scaling_; }

 private:
  torch::Tensor weight_;
  torch::Tensor lora_A_, lora_B_;
  double scaling_ = 0;
  double dropout_ = 0;
  bool merged_ = false;
};
TORCH_MODULE(LoraLinear);

}  // namespace viper::models
