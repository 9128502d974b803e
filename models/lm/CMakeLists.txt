# The language model: Llama/Mistral decoder, LoRA (and PEFT adapter folders), RoPE, the value
# head and the shared-prefix action scorer.
add_library(viper_models_lm action_scorer.cc llama.cc lora.cc peft_adapter.cc rope.cc value_head.cc)
target_include_directories(viper_models_lm PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_models_lm PUBLIC viper_models_core viper_models_formats viper::torch
  absl::status absl::statusor absl::strings nlohmann_json::nlohmann_json)
viper_torch_pch(viper_models_lm)
