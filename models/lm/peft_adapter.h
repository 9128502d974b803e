// PEFT's on-disk LoRA format: adapter_config.json + adapter_model.safetensors with PEFT's key names
// ("base_model.model.model.layers.0.self_attn.q_proj.lora_A.weight"), so adapters move both ways
// between this runtime and Python PEFT.
#pragma once

#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "models/lm/llama.h"

namespace viper::models {

struct AdapterConfig {
  LoraOptions lora;
  std::string base_model_name_or_path;
  std::string task_type = "CAUSAL_LM";
};

absl::Status SaveAdapter(const LlamaModelImpl& model, const std::string& dir, const std::string& base_model_name);
absl::StatusOr<AdapterConfig> ReadAdapterConfig(const std::string& dir);
// Enables LoRA on `model` as the config says (if not yet) and loads the tensors; every missing,
// unexpected or mis-shaped key is an error naming it and the file.
absl::Status LoadAdapter(LlamaModelImpl* model, const std::string& dir);

}  // namespace viper::models
