#include "models/florence2/davit.h"

#include <cmath>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_replace.h"
#include "models/core/layer_norm.h"

namespace viper::models {
namespace {

constexpr double kLayerNormEps = 1e-5;  // nn.LayerNorm's default, as transformers builds them

// Softmax over the last dim in at least float32 precision, back in the input's dtype.
torch::Tensor Softmax(const torch::Tensor& scores) {
  if (scores.scalar_type() == torch::kFloat32 || scores.scalar_type() == torch::kFloat64) {
    return torch::softmax(scores, -1);
  }
  return torch::softmax(scores.to(torch::kFloat32), -1).to(scores.scalar_type());
}

torch::Tensor LayerNorm(const torch::Tensor& x, const torch::Tensor& w, const torch::Tensor& b) {
  return LayerNormLastDim(x, w, b, kLayerNormEps);
}

// LayerNorm over the channels of an NCHW map.
torch::Tensor ChannelLayerNorm(const torch::Tensor& x, const torch::Tensor& w, const torch::Tensor& b) {
  return LayerNorm(x.permute({0, 2, 3, 1}), w, b).permute({0, 3, 1, 2});
}

}  // namespace

torch::Tensor RegisterNamedTensor(torch::nn::Module& m, const std::string& name, const torch::Tensor& t) {
  return m.register_parameter(absl::StrReplaceAll(name, {{".", "_"}}), t, /*requires_grad=*/false);
}

TensorShapes DaViTTensorShapes(const Florence2VisionConfig& c, const std::string& prefix) {
  TensorShapes out;
  for (int64_t s = 0; s < c.num_stages(); ++s) {
    const int64_t in = s == 0 ? c.in_channels : c.embed_dim[s - 1];
    const int64_t dim = c.embed_dim[s];
    const int64_t k = c.patch_size[s];
    const std::string conv = absl::StrCat(prefix, "convs.", s, ".");
    out.push_back({conv + "conv.weight", {dim, in, k, k}});
    out.push_back({conv + "conv.bias", {dim}});
    const int64_t norm_dim = c.patch_prenorm[s] ? in : dim;
    out.push_back({conv + "norm.weight", {norm_dim}});
    out.push_back({conv + "norm.bias", {norm_dim}});
    const int64_t hidden = c.mlp_hidden(s);
    for (int64_t b = 0; b < c.depths[s]; ++b) {
      for (const bool spatial : {true, false}) {
        const std::string p = absl::StrCat(prefix, "blocks.", s, ".", b, spatial ? ".spatial_block." : ".channel_block.");
        const std::string attn = p + (spatial ? "window_attn." : "channel_attn.");
        out.push_back({p + "conv1.weight", {dim, 1, 3, 3}});
        out.push_back({p + "conv1.bias", {dim}});
        out.push_back({p + "norm1.weight", {dim}});
        out.push_back({p + "norm1.bias", {dim}});
        out.push_back({attn + "qkv.weight", {3 * dim, dim}});
        if (c.qkv_bias) out.push_back({attn + "qkv.bias", {3 * dim}});
        out.push_back({attn + "proj.weight", {dim, dim}});
        out.push_back({attn + "proj.bias", {dim}});
        out.push_back({p + "conv2.weight", {dim, 1, 3, 3}});
        out.push_back({p + "conv2.bias", {dim}});
        out.push_back({p + "norm2.weight", {dim}});
        out.push_back({p + "norm2.bias", {dim}});
        out.push_back({p + "ffn.fc1.weight", {hidden, dim}});
        out.push_back({p + "ffn.fc1.bias", {hidden}});
        out.push_back({p + "ffn.fc2.weight", {dim, hidden}});
        out.push_back({p + "ffn.fc2.bias", {dim}});
      }
    }
  }
  return out;
}

DaViTImpl::DaViTImpl(const Florence2VisionConfig& config, const std::string& prefix, const TensorGetter& get)
    : config_(config) {
  const TensorShapes shapes = DaViTTensorShapes(config, prefix);
  size_t next = 0;
  // Tensors are fetched in DaViTTensorShapes order, so the struct fields follow the same walk.
  auto fetch = [&](const std::string& expected_suffix) {
    TORCH_CHECK(next < shapes.size(), "DaViT: tensor list exhausted");
    const auto& [name, shape] = shapes[next++];
    TORCH_CHECK(name.size() >= expected_suffix.size() &&
                    name.compare(name.size() - expected_suffix.size(), expected_suffix.size(), expected_suffix) == 0,
                "DaViT: tensor order mismatch at ", name);
    torch::Tensor t = RegisterNamedTensor(*this, name, get(name, shape));
    named_.push_back({name, t});
    return t;
  };
  auto affine = [&](const std::string& what, bool bias = true) {
    Affine a;
    a.weight = fetch(what + ".weight");
    if (bias) a.bias = fetch(what + ".bias");
    return a;
  };
  for (int64_t s = 0; s < config.num_stages(); ++s) {
    Stage stage;
    stage.conv = affine("conv");
    stage.norm = affine("norm");
    for (int64_t b = 0; b < config.depths[s]; ++b) {
      Block block;
      for (SubBlock* sub : {&block.spatial, &block.channel}) {
        sub->conv1 = affine("conv1");
        sub->norm1 = affine("norm1");
        sub->qkv = affine("qkv", config.qkv_bias);
        sub->proj = affine("proj");
        sub->conv2 = affine("conv2");
        sub->norm2 = affine("norm2");
        sub->fc1 = affine("fc1");
        sub->fc2 = affine("fc2");
      }
      stage.blocks.push_back(std::move(block));
    }
    stages_.push_back(std::move(stage));
  }
  TORCH_CHECK(next == shapes.size(), "DaViT: not every tensor was used");
}

torch::Tensor DaViTWindowAttention(const torch::Tensor& x, const torch::Tensor& qkv_weight, const torch::Tensor& qkv_bias,
                                   const torch::Tensor& proj_weight, const torch::Tensor& proj_bias, int64_t num_heads,
                                   int64_t window) {
  TORCH_CHECK(x.dim() == 4, "DaViTWindowAttention: expected [B, H, W, C], got ", x.sizes());
  const int64_t B = x.size(0), H = x.size(1), W = x.size(2), C = x.size(3);
  const int64_t pad_bottom = (window - H % window) % window;
  const int64_t pad_right = (window - W % window) % window;
  torch::Tensor h = x;
  if (pad_bottom > 0 || pad_right > 0) h = torch::constant_pad_nd(x, {0, 0, 0, pad_right, 0, pad_bottom}, 0.0);
  const int64_t Hp = H + pad_bottom, Wp = W + pad_right;
  const int64_t nh = Hp / window, nw = Wp / window, N = window * window;
  const int64_t head_dim = C / num_heads;
  // [B, nh, window, nw, window, C] -> windows [B * nh * nw, N, C]
  h = h.view({B, nh, window, nw, window, C}).permute({0, 1, 3, 2, 4, 5}).reshape({B * nh * nw, N, C});
  auto qkv = torch::linear(h, qkv_weight, qkv_bias).view({B * nh * nw, N, 3, num_heads, head_dim}).permute({2, 0, 3, 1, 4});
  auto q = qkv[0], k = qkv[1], v = qkv[2];  // [nW, heads, N, hd]
  const double scale = 1.0 / std::sqrt(static_cast<double>(head_dim));
  auto probs = Softmax(torch::matmul(q, k.transpose(-2, -1)) * scale);
  auto o = torch::matmul(probs, v).transpose(1, 2).reshape({B * nh * nw, N, C});
  o = torch::linear(o, proj_weight, proj_bias);
  o = o.view({B, nh, nw, window, window, C}).permute({0, 1, 3, 2, 4, 5}).reshape({B, Hp, Wp, C});
  if (pad_bottom > 0 || pad_right > 0) o = o.narrow(1, 0, H).narrow(2, 0, W);
  return o.reshape({B, H * W, C});
}

torch::Tensor DaViTChannelAttention(const torch::Tensor& x, const torch::Tensor& qkv_weight, const torch::Tensor& qkv_bias,
                                    const torch::Tensor& proj_weight, const torch::Tensor& proj_bias, int64_t groups) {
  TORCH_CHECK(x.dim() == 3, "DaViTChannelAttention: expected [B, N, C], got ", x.sizes());
  const int64_t B = x.size(0), N = x.size(1), C = x.size(2);
  auto qkv = torch::linear(x, qkv_weight, qkv_bias).view({B, N, 3, groups, C / groups}).permute({2, 0, 3, 4, 1});
  auto q = qkv[0], k = qkv[1], v = qkv[2];  // [B, groups, C/groups, N]
  const double scale = 1.0 / std::sqrt(static_cast<double>(N));
  auto probs = Softmax(torch::matmul(q * scale, k.transpose(-2, -1)));  // [B, g, C/g, C/g]
  auto o = torch::matmul(probs, v);                                     // [B, g, C/g, N]
  o = o.permute({0, 3, 1, 2}).reshape({B, N, C});
  return torch::linear(o, proj_weight, proj_bias);
}

torch::Tensor DaViTImpl::RunSubBlock(const SubBlock& b, const torch::Tensor& input, int64_t stage, bool spatial) const {
  const int64_t B = input.size(0), C = input.size(1), H = input.size(2), W = input.size(3);
  // Depthwise conv positional encoding + residual.
  torch::Tensor x = torch::conv2d(input, b.conv1.weight, b.conv1.bias, 1, 1, 1, C) + input;
  torch::Tensor t = x.flatten(2).transpose(1, 2);  // [B, HW, C]
  torch::Tensor h = LayerNorm(t, b.norm1.weight, b.norm1.bias);
  if (spatial) {
    h = DaViTWindowAttention(h.reshape({B, H, W, C}), b.qkv.weight, b.qkv.bias, b.proj.weight, b.proj.bias,
                             config_.num_heads[stage], config_.window_size);
  } else {
    h = DaViTChannelAttention(h, b.qkv.weight, b.qkv.bias, b.proj.weight, b.proj.bias, config_.num_groups[stage]);
  }
  t = t + h;
  x = t.transpose(1, 2).reshape({B, C, H, W});
  x = torch::conv2d(x, b.conv2.weight, b.conv2.bias, 1, 1, 1, C) + x;
  t = x.flatten(2).transpose(1, 2);
  h = LayerNorm(t, b.norm2.weight, b.norm2.bias);
  h = torch::linear(torch::gelu(torch::linear(h, b.fc1.weight, b.fc1.bias)), b.fc2.weight, b.fc2.bias);
  t = t + h;
  return t.transpose(1, 2).reshape({B, C, H, W});
}

DaViTFeatures DaViTImpl::forward(const torch::Tensor& pixels, std::vector<DaViTFeatures>* stages) {
  TORCH_CHECK(pixels.dim() == 4 && pixels.size(1) == config_.in_channels, "DaViT: expected pixels [B, ",
              config_.in_channels, ", H, W], got ", pixels.sizes());
  torch::Tensor x = pixels;
  if (stages != nullptr) stages->clear();
  for (int64_t s = 0; s < config_.num_stages(); ++s) {
    const Stage& stage = stages_[s];
    if (config_.patch_prenorm[s]) x = ChannelLayerNorm(x, stage.norm.weight, stage.norm.bias);
    x = torch::conv2d(x, stage.conv.weight, stage.conv.bias, config_.patch_stride[s], config_.patch_padding[s]);
    if (!config_.patch_prenorm[s]) x = ChannelLayerNorm(x, stage.norm.weight, stage.norm.bias).contiguous();
    for (const Block& block : stage.blocks) {
      x = RunSubBlock(block.spatial, x, s, /*spatial=*/true);
      x = RunSubBlock(block.channel, x, s, /*spatial=*/false);
    }
    if (stages != nullptr) stages->push_back({x.flatten(2).transpose(1, 2), x.size(2), x.size(3)});
  }
  return {x.flatten(2).transpose(1, 2), x.size(2), x.size(3)};
}

}  // namespace viper::models
