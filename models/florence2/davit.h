// The DaViT vision tower of Florence-2 (Ding et al., "Dual Attention Vision Transformers"), as
// transformers' Florence2VisionBackbone computes it.
//
// Stage s: a conv patch embedding (kernel/stride/padding from the config; LayerNorm after the conv
// when patch_prenorm[s] is false — stage 0 — and before it otherwise), then depths[s] blocks, each a
// spatial block followed by a channel block. Both blocks are
//   x = dwconv3x3(x) + x;  x = x + Attention(LN(x));  x = dwconv3x3(x) + x;  x = x + MLP(LN(x))
// with MLP = fc2(GELU(fc1)) (ratio mlp_ratio, exact GELU). The spatial block's attention is window
// attention (zero-pad the map bottom/right to multiples of window_size after the LayerNorm, heads
// with scale head_dim^-0.5, no relative position bias, crop back); the channel block's is
// channel-group attention (per group, channels attend to channels: softmax(q kᵀ · N^-0.5) with N the
// number of spatial tokens). Drop path is training-only and ignored.
#pragma once

#include <functional>
#include <string>
#include <utility>
#include <vector>

#include <torch/torch.h>

#include "models/florence2/florence2_config.h"

namespace viper::models {

// Returns the tensor stored under `name` (checked to have `shape`), on the model's device and dtype.
using TensorGetter = std::function<torch::Tensor(const std::string& name, const std::vector<int64_t>& shape)>;
using TensorShapes = std::vector<std::pair<std::string, std::vector<int64_t>>>;

// One stage's output: tokens [B, height * width, C] in row-major order.
struct DaViTFeatures {
  torch::Tensor tokens;
  int64_t height = 0;
  int64_t width = 0;
};

// transformers' names (after `prefix`, e.g. "model.vision_tower.") and shapes of every tower tensor:
// convs.{s}.conv.{weight,bias}, convs.{s}.norm.{weight,bias},
// blocks.{s}.{b}.{spatial_block,channel_block}.{conv1,norm1,conv2,norm2}.{weight,bias},
// blocks.{s}.{b}.spatial_block.window_attn.{qkv,proj}.{weight,bias} (qkv.bias only with qkv_bias),
// blocks.{s}.{b}.channel_block.channel_attn.{qkv,proj}.{weight,bias}, ….ffn.{fc1,fc2}.{weight,bias}.
TensorShapes DaViTTensorShapes(const Florence2VisionConfig& config, const std::string& prefix);

class DaViTImpl : public torch::nn::Module {
 public:
  // Fetches every tensor DaViTTensorShapes lists through `get` (names with `prefix`).
  DaViTImpl(const Florence2VisionConfig& config, const std::string& prefix, const TensorGetter& get);

  // pixels [B, in_channels, H, W] (already normalised) -> the last stage's features. When `stages`
  // is given it receives every stage's output (stage 0 first).
  DaViTFeatures forward(const torch::Tensor& pixels, std::vector<DaViTFeatures>* stages = nullptr);

  const Florence2VisionConfig& config() const { return config_; }
  // (full name, tensor) of every weight, in DaViTTensorShapes order; handles share storage.
  const std::vector<std::pair<std::string, torch::Tensor>>& named_tensors() const { return named_; }

 private:
  struct Affine {  // LayerNorm, Linear or conv weight + bias (bias may be undefined)
    torch::Tensor weight, bias;
  };
  struct SubBlock {
    Affine conv1, norm1, qkv, proj, conv2, norm2, fc1, fc2;
  };
  struct Block {
    SubBlock spatial, channel;
  };
  struct Stage {
    Affine conv, norm;
    std::vector<Block> blocks;
  };

  torch::Tensor RunSubBlock(const SubBlock& b, const torch::Tensor& x, int64_t stage, bool spatial) const;

  Florence2VisionConfig config_;
  std::vector<Stage> stages_;
  std::vector<std::pair<std::string, torch::Tensor>> named_;
};
TORCH_MODULE(DaViT);

// Window attention over a [B, H, W, C] map (already layer-normed): pads H and W with zeros up to
// multiples of `window`, attends within each window, projects, crops. Returns [B, H * W, C].
torch::Tensor DaViTWindowAttention(const torch::Tensor& x, const torch::Tensor& qkv_weight, const torch::Tensor& qkv_bias,
                                   const torch::Tensor& proj_weight, const torch::Tensor& proj_bias, int64_t num_heads,
                                   int64_t window);

// Channel-group attention over tokens [B, N, C]: q, k, v [B, groups, C/groups, N]; softmax over
// (q · N^-0.5) kᵀ; output channels back in group-major order; projected. Returns [B, N, C].
torch::Tensor DaViTChannelAttention(const torch::Tensor& x, const torch::Tensor& qkv_weight, const torch::Tensor& qkv_bias,
                                    const torch::Tensor& proj_weight, const torch::Tensor& proj_bias, int64_t groups);

// Registers `t` as a (frozen) parameter of `m` under `name` with dots replaced by '_'.
torch::Tensor RegisterNamedTensor(torch::nn::Module& m, const std::string& name, const torch::Tensor& t);

}  // namespace viper::models
