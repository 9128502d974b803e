#include "models/lm/value_head.h"

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "models/formats/safetensors.h"

namespace viper::models {

ValueHeadImpl::ValueHeadImpl(int64_t hidden_size, int64_t width, uint64_t seed)
    : hidden_size_(hidden_size), width_(width) {
  torch::manual_seed(seed);
  fc1_ = register_module("fc1", torch::nn::Linear(hidden_size, width));
  fc2_ = register_module("fc2", torch::nn::Linear(width, width));
  out_ = register_module("out", torch::nn::Linear(width, 1));
  // A fresh critic predicts 0 for every state: with random output weights its first value loss
  // is ~10 on 0/1 returns, and that gradient fills the shared grad-norm clip of the first updates.
  torch::NoGradGuard no_grad;
  out_->weight.zero_();
  out_->bias.zero_();
}

torch::Tensor ValueHeadImpl::forward(const torch::Tensor& hidden) {
  auto h = hidden.to(fc1_->weight.scalar_type());
  h = torch::relu(fc1_(h));
  h = torch::relu(fc2_(h));
  return out_(h).squeeze(-1);
}

absl::Status ValueHeadImpl::Save(const std::string& path) const {
  std::vector<std::pair<std::string, torch::Tensor>> tensors;
  for (const auto& p : named_parameters()) {
    tensors.push_back({absl::StrCat("value_head.", p.key()), p.value().detach().to(torch::kCPU).contiguous()});
  }
  return WriteSafetensors(path, tensors, {{"format", "pt"}, {"hidden_size", absl::StrCat(hidden_size_)},
                                          {"width", absl::StrCat(width_)}});
}

absl::Status ValueHeadImpl::Load(const std::string& path) {
  auto file = SafetensorsFile::Open(path);
  if (!file.ok()) return file.status();
  torch::NoGradGuard no_grad;
  for (auto& p : named_parameters()) {
    const std::string key = absl::StrCat("value_head.", p.key());
    if (!(*file)->Has(key)) return absl::InvalidArgumentError(absl::StrCat(path, ": missing tensor ", key));
    auto t = (*file)->Get(key);
    if (!t.ok()) return t.status();
    if (t->sizes() != p.value().sizes()) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": tensor ", key, " has shape "
                                                     "[", absl::StrJoin(t->sizes().vec(), ","), "], expected [",
                                                     absl::StrJoin(p.value().sizes().vec(), ","), "]"));
    }
    p.value().copy_(t->to(p.value().scalar_type()));
  }
  return absl::OkStatus();
}

}  // namespace viper::models
