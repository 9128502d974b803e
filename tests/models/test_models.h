// Small random models shared by the model tests.
#pragma once

#include <filesystem>
#include <string>

#include "models/lm/llama.h"

namespace viper::models::testing {

inline LlamaConfig TinyConfig(bool sliding_window = false, bool tied = false) {
  LlamaConfig c = TinyLlamaConfig(/*vocab=*/97, /*hidden=*/64, /*layers=*/2, /*heads=*/4, /*kv_heads=*/2,
                                  /*intermediate=*/96);
  c.max_position_embeddings = 256;
  c.tie_word_embeddings = tied;
  if (sliding_window) {
    c.model_type = "mistral";
    c.sliding_window = 6;
  }
  return c;
}

// LoRA with non-zero B so the adapter actually changes the outputs.
inline void EnableRandomLora(LlamaModelImpl& model, uint64_t seed, LoraOptions options = {}) {
  options.r = 4;
  options.alpha = 8;
  options.dropout = 0.0;
  torch::manual_seed(seed);  // lora_A's kaiming init draws from torch's global generator
  model.EnableLora(options);
  auto gen = at::detail::createCPUGenerator(seed);
  torch::NoGradGuard no_grad;
  for (auto& [name, t] : model.LoraTensors()) {
    if (name.find("lora_B") != std::string::npos) t.copy_(at::normal(0.0, 0.05, t.sizes(), gen));
  }
}

inline std::string TempDir(const std::string& name) {
  auto dir = std::filesystem::temp_directory_path() / ("viper_test_" + name + "_" + std::to_string(::getpid()));
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir.string();
}

}  // namespace viper::models::testing
