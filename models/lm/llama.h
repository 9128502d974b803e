// The Llama / Mistral decoder (RMSNorm, RoPE incl. llama3 scaling, GQA, sliding window, tied
// embeddings) with LoRA-capable projections, loading Hugging Face checkpoint folders as published.
#pragma once

#include <torch/torch.h>

#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "models/formats/hf_config.h"
#include "models/core/kv_cache.h"
#include "models/lm/lora.h"
#include "models/lm/rope.h"

namespace viper::models {

class RmsNormImpl : public torch::nn::Module {
 public:
  RmsNormImpl(torch::Tensor weight, double eps);
  torch::Tensor forward(const torch::Tensor& x);
  const torch::Tensor& weight() const { return weight_; }

 private:
  torch::Tensor weight_;
  double eps_;
};
TORCH_MODULE(RmsNorm);

struct DecoderLayerImpl : torch::nn::Module {
  RmsNorm input_layernorm{nullptr}, post_attention_layernorm{nullptr};
  LoraLinear q_proj{nullptr}, k_proj{nullptr}, v_proj{nullptr}, o_proj{nullptr};
  LoraLinear gate_proj{nullptr}, up_proj{nullptr}, down_proj{nullptr};
  LoraLinear* Projection(const std::string& name);
  const LoraLinear* Projection(const std::string& name) const {
    return const_cast<DecoderLayerImpl*>(this)->Projection(name);
  }
};
TORCH_MODULE(DecoderLayer);

class LlamaModelImpl : public torch::nn::Module {
 public:
  // Loads config.json + model.safetensors (or a sharded index) from `dir`, converting weights to
  // `dtype` on `device`. Every missing tensor or wrong shape is an error naming it and the file.
  static absl::StatusOr<std::shared_ptr<LlamaModelImpl>> FromFolder(
      const std::string& dir, torch::Device device = torch::kCPU,
      torch::ScalarType dtype = torch::kFloat32);
  // Random weights (normal, std 0.02, like transformers' init) for tests and the embedded default.
  static std::shared_ptr<LlamaModelImpl> Random(const LlamaConfig& config, uint64_t seed);
  // Writes config.json + model.safetensors in Hugging Face's layout (loadable by FromFolder and
  // by transformers).
  absl::Status SaveFolder(const std::string& dir) const;

  const LlamaConfig& config() const { return config_; }
  int64_t hidden_size() const { return config_.hidden_size; }

  void EnableLora(const LoraOptions& options);
  bool has_lora() const { return lora_enabled_; }
  const LoraOptions& lora_options() const { return lora_options_; }
  // PEFT key -> tensor, e.g. "base_model.model.model.layers.0.self_attn.q_proj.lora_A.weight".
  std::vector<std::pair<std::string, torch::Tensor>> LoraTensors() const;
  std::vector<torch::Tensor> TrainableParameters() const;
  void MergeLora();
  void UnmergeLora();

  torch::Tensor Embed(const torch::Tensor& ids) const;  // [..] -> [.., H]
  // Runs the decoder over `embeds` [B, T, H] at `positions` [B, T] where `valid` [B, T] marks real
  // tokens; attends to `past` (may be null) and itself causally. Returns the final-norm hidden
  // states [B, T, H]; if `present` is given, it receives this chunk's keys/values.
  torch::Tensor Forward(const torch::Tensor& embeds, const torch::Tensor& positions,
                        const torch::Tensor& valid, const KVCache* past, KVCache* present);
  // Continuations against a prompt cache: ids [B, C, M] at positions [B, C, M] with valid [B, C,
  // M]; row (b, c) attends to prompt b's cache and causally to its own tokens. Returns [B, C, M,
  // H].
  torch::Tensor ForwardContinuations(const torch::Tensor& ids, const torch::Tensor& positions,
                                     const torch::Tensor& valid, const KVCache& prefix);
  // A tree of continuation tokens against a prompt cache (the candidates' shared prefixes, each
  // run once): node n of prompt b is token ids[b, n] at positions[b, n] and attends to prompt b's
  // cache and to the nodes m where attends[b, n, m] is true (its ancestors and itself). A padding
  // node should attend to itself. Returns the final-norm hidden states [B, N, H].
  torch::Tensor ForwardTree(const torch::Tensor& ids, const torch::Tensor& positions,
                            const torch::Tensor& attends, const KVCache& prefix);
  torch::Tensor Logits(const torch::Tensor& hidden) const;

 private:
  explicit LlamaModelImpl(LlamaConfig config);
  void Build(const std::function<torch::Tensor(const std::string&, std::vector<int64_t>)>& get);
  // The decoder layers over hidden states x [B, T, H] at `positions`, attending to `past` (may be
  // null; its keys first) and to x's own tokens where `allowed` [B, 1, T, S] says; `present`
  // (may be null) receives the layers' keys/values. Returns the final-norm hidden states.
  torch::Tensor RunLayers(torch::Tensor x, const torch::Tensor& positions, const KVCache* past,
                          const torch::Tensor& allowed, KVCache* present);
  torch::Tensor AllowedMask(const torch::Tensor& q_pos, const torch::Tensor& k_pos,
                            const torch::Tensor& k_valid) const;

  LlamaConfig config_;
  torch::Tensor embed_tokens_;
  torch::Tensor lm_head_;  // undefined when tied
  std::vector<DecoderLayer> layers_;
  RmsNorm norm_{nullptr};
  RotaryEmbedding rope_;
  LoraOptions lora_options_;
  bool lora_enabled_ = false;
};

// Hugging Face names of every base tensor of a config, with shapes.
std::vector<std::pair<std::string, std::vector<int64_t>>> LlamaTensorShapes(
    const LlamaConfig& config);

}  // namespace viper::models
