// Hugging Face config.json for the Llama and Mistral decoder-only families: parsing with full
// validation, writing a file transformers loads, and the published shapes.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace viper::models {

// `rope_scaling` (or, in newer transformers files, the scaling part of `rope_parameters`).
struct RopeScaling {
  std::string rope_type;  // "llama3" or "linear"
  double factor = 1.0;
  // llama3 only.
  double low_freq_factor = 1.0;
  double high_freq_factor = 4.0;
  int64_t original_max_position_embeddings = 8192;
};

struct LlamaConfig {
  std::string model_type = "llama";  // "llama" or "mistral"
  int64_t vocab_size = 0;
  int64_t hidden_size = 0;
  int64_t intermediate_size = 0;
  int64_t num_hidden_layers = 0;
  int64_t num_attention_heads = 0;
  int64_t num_key_value_heads = 0;  // defaults to num_attention_heads
  int64_t head_dim = 0;             // defaults to hidden_size / num_attention_heads
  int64_t max_position_embeddings = 0;
  double rms_norm_eps = 1e-6;
  double rope_theta = 10000.0;
  std::optional<RopeScaling> rope_scaling;  // absent, null or rope_type "default" → none
  bool tie_word_embeddings = false;
  std::optional<int64_t> sliding_window;  // Mistral v0.1: 4096; null/absent → full attention
  std::optional<int64_t> bos_token_id;
  std::vector<int64_t> eos_token_ids;  // `eos_token_id` may be one id or a list
  std::optional<int64_t> pad_token_id;
  std::string torch_dtype;  // "bfloat16", "float16", "float32", ... or empty when absent

  int64_t num_kv_groups() const { return num_attention_heads / num_key_value_heads; }
};

// Reads `path_or_folder`, or `path_or_folder/config.json` when it is a folder.
absl::StatusOr<LlamaConfig> LoadLlamaConfig(const std::string& path_or_folder);

// Parses config.json text; `source` names the file in every error. Unsupported features
// (attention_bias/mlp_bias true, hidden_act other than silu, rope scaling other than llama3/linear)
// are Unimplemented errors naming the field.
absl::StatusOr<LlamaConfig> ParseLlamaConfig(absl::string_view json_text, absl::string_view source);

// The checks ParseLlamaConfig applies after reading the fields: positive sizes, heads dividing
// hidden_size (when head_dim is derived), KV heads dividing heads, even head_dim, rope scaling
// parameters, token ids inside the vocabulary.
absl::Status ValidateLlamaConfig(const LlamaConfig& config, absl::string_view source);

// Writes a config.json transformers loads (architectures LlamaForCausalLM / MistralForCausalLM)
// after validating; atomic (temporary file + rename).
absl::Status WriteLlamaConfig(const LlamaConfig& config, const std::string& path);
// The JSON text WriteLlamaConfig writes.
std::string LlamaConfigToJson(const LlamaConfig& config);

// A small Llama for tests: head_dim = hidden / heads, 2048 positions, rms_norm_eps 1e-5,
// θ 1e4, untied, bos 1 and eos 2 (when the vocabulary has them), float32.
LlamaConfig TinyLlamaConfig(int64_t vocab_size, int64_t hidden_size, int64_t num_layers,
                            int64_t num_heads, int64_t num_kv_heads, int64_t intermediate_size);
// meta-llama/Llama-3.2-1B as published.
LlamaConfig Llama32_1BShape();
// mistralai/Mistral-7B-v0.1 as published.
LlamaConfig Mistral7BShape();

}  // namespace viper::models
