// The critic for PPO: an MLP on the final hidden state of the last prompt token (lamorel's shape:
// hidden -> 1024 -> 1024 -> 1), saved beside the adapter as value_head.safetensors.
#pragma once

#include <string>

#include <torch/torch.h>

#include "absl/status/status.h"

namespace viper::models {

class ValueHeadImpl : public torch::nn::Module {
 public:
  ValueHeadImpl(int64_t hidden_size, int64_t width = 1024, uint64_t seed = 0);
  torch::Tensor forward(const torch::Tensor& hidden);  // [.., H] -> [..]
  int64_t hidden_size() const { return hidden_size_; }
  int64_t width() const { return width_; }

  absl::Status Save(const std::string& path) const;
  // Loads weights saved by Save; shapes must match this head.
  absl::Status Load(const std::string& path);

 private:
  int64_t hidden_size_, width_;
  torch::nn::Linear fc1_{nullptr}, fc2_{nullptr}, out_{nullptr};
};
TORCH_MODULE(ValueHead);

}  // namespace viper::models
