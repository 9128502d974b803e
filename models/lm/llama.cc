#include "models/lm/llama.h"

#include <filesystem>

#include "absl/strings/str_cat.h"
#include "models/core/attention.h"
#include "models/formats/safetensors.h"

namespace viper::models {

RmsNormImpl::RmsNormImpl(torch::Tensor weight, double eps) : eps_(eps) {
  weight_ = register_parameter("weight", std::move(weight), /*requires_grad=*/false);
}

torch::Tensor RmsNormImpl::forward(const torch::Tensor& x) {
  // As transformers does: normalise in float32, cast back, then scale.
  auto xf = x.to(torch::kFloat32);
  auto normed = xf * torch::rsqrt(xf.pow(2).mean(-1, /*keepdim=*/true) + eps_);
  return weight_ * normed.to(x.scalar_type());
}

LoraLinear* DecoderLayerImpl::Projection(const std::string& name) {
  if (name == "q_proj") return &q_proj;
  if (name == "k_proj") return &k_proj;
  if (name == "v_proj") return &v_proj;
  if (name == "o_proj") return &o_proj;
  if (name == "gate_proj") return &gate_proj;
  if (name == "up_proj") return &up_proj;
  if (name == "down_proj") return &down_proj;
  return nullptr;
}

namespace {
const std::vector<std::string> kAttentionProjections = {"q_proj", "k_proj", "v_proj", "o_proj"};
const std::vector<std::string> kMlpProjections = {"gate_proj", "up_proj", "down_proj"};

std::string ProjectionKey(int layer, const std::string& proj) {
  const bool attention = proj.size() == 6 && proj[1] == '_';  // q_proj, k_proj, v_proj, o_proj
  return absl::StrCat("model.layers.", layer, attention ? ".self_attn." : ".mlp.", proj);
}
}  // namespace

std::vector<std::pair<std::string, std::vector<int64_t>>> LlamaTensorShapes(const LlamaConfig& c) {
  const int64_t h = c.hidden_size, d = c.head_dim, nh = c.num_attention_heads,
                kvh = c.num_key_value_heads;
  std::vector<std::pair<std::string, std::vector<int64_t>>> out;
  out.push_back({"model.embed_tokens.weight", {c.vocab_size, h}});
  for (int i = 0; i < c.num_hidden_layers; ++i) {
    const std::string p = absl::StrCat("model.layers.", i, ".");
    out.push_back({p + "input_layernorm.weight", {h}});
    out.push_back({p + "self_attn.q_proj.weight", {nh * d, h}});
    out.push_back({p + "self_attn.k_proj.weight", {kvh * d, h}});
    out.push_back({p + "self_attn.v_proj.weight", {kvh * d, h}});
    out.push_back({p + "self_attn.o_proj.weight", {h, nh * d}});
    out.push_back({p + "post_attention_layernorm.weight", {h}});
    out.push_back({p + "mlp.gate_proj.weight", {c.intermediate_size, h}});
    out.push_back({p + "mlp.up_proj.weight", {c.intermediate_size, h}});
    out.push_back({p + "mlp.down_proj.weight", {h, c.intermediate_size}});
  }
  out.push_back({"model.norm.weight", {h}});
  if (!c.tie_word_embeddings) out.push_back({"lm_head.weight", {c.vocab_size, h}});
  return out;
}

LlamaModelImpl::LlamaModelImpl(LlamaConfig config) : config_(std::move(config)), rope_(config_) {}

void LlamaModelImpl::Build(
    const std::function<torch::Tensor(const std::string&, std::vector<int64_t>)>& get) {
  const auto shapes = LlamaTensorShapes(config_);
  auto shape_of = [&](const std::string& name) {
    for (const auto& [n, s] : shapes)
      if (n == name) return s;
    return std::vector<int64_t>{};
  };
  auto fetch = [&](const std::string& name) { return get(name, shape_of(name)); };
  embed_tokens_ = register_parameter("embed_tokens", fetch("model.embed_tokens.weight"), false);
  for (int i = 0; i < config_.num_hidden_layers; ++i) {
    DecoderLayer layer;
    const std::string p = absl::StrCat("model.layers.", i, ".");
    layer->input_layernorm = layer->register_module(
        "input_layernorm", RmsNorm(fetch(p + "input_layernorm.weight"), config_.rms_norm_eps));
    layer->post_attention_layernorm = layer->register_module(
        "post_attention_layernorm",
        RmsNorm(fetch(p + "post_attention_layernorm.weight"), config_.rms_norm_eps));
    for (const auto* group : {&kAttentionProjections, &kMlpProjections}) {
      for (const std::string& proj : *group) {
        *layer->Projection(proj) =
            layer->register_module(proj, LoraLinear(fetch(ProjectionKey(i, proj) + ".weight")));
      }
    }
    layers_.push_back(register_module(absl::StrCat("layer", i), layer));
  }
  norm_ = register_module("norm", RmsNorm(fetch("model.norm.weight"), config_.rms_norm_eps));
  if (!config_.tie_word_embeddings)
    lm_head_ = register_parameter("lm_head", fetch("lm_head.weight"), false);
}

absl::StatusOr<std::shared_ptr<LlamaModelImpl>> LlamaModelImpl::FromFolder(
    const std::string& dir, torch::Device device, torch::ScalarType dtype) {
  auto config = LoadLlamaConfig(dir);
  if (!config.ok()) return config.status();
  auto tensors = CheckpointTensors::OpenFolder(dir);
  if (!tensors.ok()) return tensors.status();
  // Verify everything before building, so a bad checkpoint is one clear error.
  for (const auto& [name, shape] : LlamaTensorShapes(*config)) {
    auto t = tensors->GetChecked(name, shape, dtype);
    if (!t.ok()) return t.status();
  }
  std::shared_ptr<LlamaModelImpl> model(new LlamaModelImpl(*config));
  model->Build([&](const std::string& name, std::vector<int64_t> shape) {
    return tensors->GetChecked(name, shape, dtype).value().to(device).clone();
  });
  return model;
}

std::shared_ptr<LlamaModelImpl> LlamaModelImpl::Random(const LlamaConfig& config, uint64_t seed) {
  std::shared_ptr<LlamaModelImpl> model(new LlamaModelImpl(config));
  auto gen = at::detail::createCPUGenerator(seed);
  model->Build([&](const std::string& name, std::vector<int64_t> shape) {
    if (shape.size() == 1) return torch::ones(shape);
    return at::normal(0.0, 0.02, shape, gen);
  });
  return model;
}

absl::Status LlamaModelImpl::SaveFolder(const std::string& dir) const {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot create ", dir, ": ", ec.message()));
  if (absl::Status s = WriteLlamaConfig(config_, dir + "/config.json"); !s.ok()) return s;
  std::vector<std::pair<std::string, torch::Tensor>> tensors;
  tensors.push_back({"model.embed_tokens.weight", embed_tokens_});
  for (int i = 0; i < config_.num_hidden_layers; ++i) {
    const std::string p = absl::StrCat("model.layers.", i, ".");
    const DecoderLayer& layer = layers_[i];
    tensors.push_back({p + "input_layernorm.weight", layer->input_layernorm->weight()});
    tensors.push_back(
        {p + "post_attention_layernorm.weight", layer->post_attention_layernorm->weight()});
    for (const auto* group : {&kAttentionProjections, &kMlpProjections}) {
      for (const std::string& proj : *group) {
        const LoraLinear& l = *layer->Projection(proj);
        TORCH_CHECK(!l->merged(),
                    "SaveFolder with merged LoRA would save the adapter into the base");
        tensors.push_back({ProjectionKey(i, proj) + ".weight", l->weight()});
      }
    }
  }
  tensors.push_back({"model.norm.weight", norm_->weight()});
  if (lm_head_.defined()) tensors.push_back({"lm_head.weight", lm_head_});
  for (auto& [name, t] : tensors) t = t.detach().to(torch::kCPU).contiguous();
  return WriteSafetensors(dir + "/model.safetensors", tensors, {{"format", "pt"}});
}

void LlamaModelImpl::EnableLora(const LoraOptions& options) {
  for (auto& layer : layers_) {
    for (const std::string& target : options.target_modules) {
      LoraLinear* proj = layer->Projection(target);
      TORCH_CHECK(proj != nullptr, "unknown LoRA target module '", target, "'");
      (*proj)->EnableLora(options);
    }
  }
  lora_options_ = options;
  lora_enabled_ = true;
}

std::vector<std::pair<std::string, torch::Tensor>> LlamaModelImpl::LoraTensors() const {
  std::vector<std::pair<std::string, torch::Tensor>> out;
  if (!lora_enabled_) return out;
  for (int i = 0; i < config_.num_hidden_layers; ++i) {
    for (const std::string& target : lora_options_.target_modules) {
      const LoraLinear& proj = *layers_[i]->Projection(target);
      const std::string key = absl::StrCat("base_model.model.", ProjectionKey(i, target));
      out.push_back({key + ".lora_A.weight", proj->lora_A()});
      out.push_back({key + ".lora_B.weight", proj->lora_B()});
    }
  }
  return out;
}

std::vector<torch::Tensor> LlamaModelImpl::TrainableParameters() const {
  std::vector<torch::Tensor> out;
  for (const auto& [name, t] : LoraTensors()) out.push_back(t);
  return out;
}

void LlamaModelImpl::MergeLora() {
  for (auto& layer : layers_)
    for (const auto& t : lora_options_.target_modules) (*layer->Projection(t))->Merge();
}
void LlamaModelImpl::UnmergeLora() {
  for (auto& layer : layers_)
    for (const auto& t : lora_options_.target_modules) (*layer->Projection(t))->Unmerge();
}

torch::Tensor LlamaModelImpl::Embed(const torch::Tensor& ids) const {
  return torch::embedding(embed_tokens_, ids);
}

torch::Tensor LlamaModelImpl::AllowedMask(const torch::Tensor& q_pos, const torch::Tensor& k_pos,
                                          const torch::Tensor& k_valid) const {
  // q_pos [B, T], k_pos [B, S], k_valid [B, S] -> [B, 1, T, S]
  auto diff = q_pos.unsqueeze(-1) - k_pos.unsqueeze(1);  // [B, T, S]
  auto allowed = (diff >= 0).logical_and(k_valid.unsqueeze(1));
  if (config_.sliding_window.has_value())
    allowed = allowed.logical_and(diff < *config_.sliding_window);
  return allowed.unsqueeze(1);
}

torch::Tensor LlamaModelImpl::Forward(const torch::Tensor& embeds, const torch::Tensor& positions,
                                      const torch::Tensor& valid, const KVCache* past,
                                      KVCache* present) {
  const bool has_past = past != nullptr && past->length() > 0;
  torch::Tensor k_pos = positions, k_valid = valid;
  if (has_past) {
    k_pos = torch::cat({past->positions, positions}, 1);
    k_valid = torch::cat({past->valid, valid}, 1);
  }
  if (present != nullptr) {
    present->layers.clear();
    present->positions = positions;
    present->valid = valid;
  }
  return RunLayers(embeds, positions, has_past ? past : nullptr,
                   AllowedMask(positions, k_pos, k_valid), present);
}

torch::Tensor LlamaModelImpl::RunLayers(torch::Tensor x, const torch::Tensor& positions,
                                        const KVCache* past, const torch::Tensor& allowed,
                                        KVCache* present) {
  const int64_t B = x.size(0), T = x.size(1);
  const int64_t nh = config_.num_attention_heads, kvh = config_.num_key_value_heads,
                d = config_.head_dim;
  auto [cos, sin] = rope_.CosSin(positions);
  for (size_t li = 0; li < layers_.size(); ++li) {
    DecoderLayer& layer = layers_[li];
    auto h = layer->input_layernorm(x);
    auto q = ApplyRotary(layer->q_proj(h).view({B, T, nh, d}).transpose(1, 2), cos, sin);
    auto k = ApplyRotary(layer->k_proj(h).view({B, T, kvh, d}).transpose(1, 2), cos, sin);
    auto v = layer->v_proj(h).view({B, T, kvh, d}).transpose(1, 2);
    if (present != nullptr) present->layers.push_back({k, v});
    torch::Tensor k_all = k, v_all = v;
    if (past != nullptr) {
      k_all = torch::cat({past->layers[li].k, k}, 2);
      v_all = torch::cat({past->layers[li].v, v}, 2);
    }
    auto attn =
        MaskedAttention(q, RepeatKvHeads(k_all, nh / kvh), RepeatKvHeads(v_all, nh / kvh), allowed);
    x = x + layer->o_proj(attn.transpose(1, 2).reshape({B, T, nh * d}));
    auto m = layer->post_attention_layernorm(x);
    x = x + layer->down_proj(torch::silu(layer->gate_proj(m)) * layer->up_proj(m));
  }
  return norm_(x);
}

torch::Tensor LlamaModelImpl::ForwardContinuations(const torch::Tensor& ids,
                                                   const torch::Tensor& positions,
                                                   const torch::Tensor& valid,
                                                   const KVCache& prefix) {
  const int64_t B = ids.size(0), C = ids.size(1), M = ids.size(2);
  const int64_t nh = config_.num_attention_heads, kvh = config_.num_key_value_heads,
                d = config_.head_dim;
  const int64_t groups = nh / kvh;
  auto flat_pos = positions.reshape({B, C * M});
  auto [cos, sin] = rope_.CosSin(flat_pos);  // [B, CM, d]
  // Prompt keys each continuation token may see: valid, not later, inside the sliding window.
  auto diff_p = flat_pos.unsqueeze(-1) - prefix.positions.unsqueeze(1);  // [B, CM, P]
  auto prefix_allowed = (diff_p >= 0).logical_and(prefix.valid.unsqueeze(1));
  // Own tokens: causal within the row and valid.
  auto diff_s = positions.unsqueeze(-1) - positions.unsqueeze(-2);  // [B, C, M, M]
  auto self_allowed = (diff_s >= 0).logical_and(valid.unsqueeze(-2));
  if (config_.sliding_window.has_value()) {
    prefix_allowed = prefix_allowed.logical_and(diff_p < *config_.sliding_window);
    self_allowed = self_allowed.logical_and(diff_s < *config_.sliding_window);
  }
  prefix_allowed = prefix_allowed.unsqueeze(1);
  self_allowed = self_allowed.unsqueeze(1);

  torch::Tensor x = Embed(ids).reshape({B, C * M, config_.hidden_size});
  for (size_t li = 0; li < layers_.size(); ++li) {
    DecoderLayer& layer = layers_[li];
    auto h = layer->input_layernorm(x);
    auto q = ApplyRotary(layer->q_proj(h).view({B, C * M, nh, d}).transpose(1, 2), cos, sin);
    auto k = ApplyRotary(layer->k_proj(h).view({B, C * M, kvh, d}).transpose(1, 2), cos, sin);
    auto v = layer->v_proj(h).view({B, C * M, kvh, d}).transpose(1, 2);
    auto to5 = [&](const torch::Tensor& t, int64_t heads) {
      return t.reshape({B, heads, C, M, d});
    };
    auto attn = PrefixAttention(
        to5(q, nh), to5(RepeatKvHeads(k, groups), nh), to5(RepeatKvHeads(v, groups), nh),
        RepeatKvHeads(prefix.layers[li].k, groups), RepeatKvHeads(prefix.layers[li].v, groups),
        prefix_allowed, self_allowed);  // [B, H, C, M, d]
    attn = attn.reshape({B, nh, C * M, d}).transpose(1, 2).reshape({B, C * M, nh * d});
    x = x + layer->o_proj(attn);
    auto m = layer->post_attention_layernorm(x);
    x = x + layer->down_proj(torch::silu(layer->gate_proj(m)) * layer->up_proj(m));
  }
  return norm_(x).reshape({B, C, M, config_.hidden_size});
}

torch::Tensor LlamaModelImpl::ForwardTree(const torch::Tensor& ids, const torch::Tensor& positions,
                                          const torch::Tensor& attends, const KVCache& prefix) {
  auto prefix_allowed = AllowedMask(positions, prefix.positions, prefix.valid);  // [B, 1, N, P]
  auto self_allowed = attends;
  if (config_.sliding_window.has_value()) {
    auto diff = positions.unsqueeze(-1) - positions.unsqueeze(-2);
    self_allowed = self_allowed.logical_and(diff < *config_.sliding_window);
  }
  const auto allowed =
      torch::cat({prefix_allowed, self_allowed.unsqueeze(1)}, -1);  // [B, 1, N, P + N]
  return RunLayers(Embed(ids), positions, &prefix, allowed, nullptr);
}

torch::Tensor LlamaModelImpl::Logits(const torch::Tensor& hidden) const {
  const torch::Tensor& w = lm_head_.defined() ? lm_head_ : embed_tokens_;
  return torch::matmul(hidden, w.t());
}

}  // namespace viper::models
