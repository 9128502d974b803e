#include "models/lm/lora.h"

#include <algorithm>
#include <cmath>

namespace viper::models {

double LoraOptions::scaling() const { return use_rslora ? alpha / std::sqrt(static_cast<double>(r)) : alpha / r; }

bool LoraOptions::Targets(const std::string& module_name) const {
  return std::find(target_modules.begin(), target_modules.end(), module_name) != target_modules.end();
}

LoraLinearImpl::LoraLinearImpl(torch::Tensor weight) {
  weight_ = register_parameter("weight", std::move(weight), /*requires_grad=*/false);
}

void LoraLinearImpl::EnableLora(const LoraOptions& options) {
  TORCH_CHECK(!merged_, "EnableLora on a merged layer");
  const int64_t out = weight_.size(0), in = weight_.size(1);
  auto opts = torch::TensorOptions().dtype(weight_.scalar_type()).device(weight_.device());
  auto a = torch::empty({options.r, in}, opts);
  torch::nn::init::kaiming_uniform_(a, std::sqrt(5.0));
  lora_A_ = register_parameter("lora_A", a, /*requires_grad=*/true);
  lora_B_ = register_parameter("lora_B", torch::zeros({out, options.r}, opts), /*requires_grad=*/true);
  scaling_ = options.scaling();
  dropout_ = options.dropout;
}

torch::Tensor LoraLinearImpl::forward(const torch::Tensor& x) {
  auto y = torch::matmul(x, weight_.t());
  if (!has_lora() || merged_) return y;
  auto h = dropout_ > 0 ? torch::dropout(x, dropout_, is_training()) : x;
  return y + torch::matmul(torch::matmul(h, lora_A_.t()), lora_B_.t()) * scaling_;
}

void LoraLinearImpl::Merge() {
  if (!has_lora() || merged_) return;
  torch::NoGradGuard no_grad;
  weight_.add_(torch::matmul(lora_B_, lora_A_) * scaling_);
  merged_ = true;
}

void LoraLinearImpl::Unmerge() {
  if (!merged_) return;
  torch::NoGradGuard no_grad;
  weight_.sub_(torch::matmul(lora_B_, lora_A_) * scaling_);
  merged_ = false;
}

}  // namespace viper::models
