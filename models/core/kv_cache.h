// Keys and values a decoder computed for a batch of sequences, with each key's position and
// whether it is a real token (right padding leaves invalid slots).
#pragma once

#include <vector>

#include <torch/torch.h>

namespace viper::models {

struct LayerKV {
  torch::Tensor k;  // [B, KVH, S, D], RoPE already applied
  torch::Tensor v;  // [B, KVH, S, D]
};

struct KVCache {
  std::vector<LayerKV> layers;
  torch::Tensor positions;  // int64 [B, S]
  torch::Tensor valid;      // bool [B, S]

  int64_t length() const { return positions.defined() ? positions.size(1) : 0; }
  // Appends newly computed keys/values of one step (or chunk) for every layer.
  void Append(const KVCache& step);
};

}  // namespace viper::models
