# Tensor files (safetensors, sharded checkpoints) and Hugging Face Llama/Mistral config.json.
add_library(viper_models_formats safetensors.cc hf_config.cc)
target_include_directories(viper_models_formats PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_models_formats PUBLIC
  viper_common viper::torch absl::status absl::statusor absl::strings absl::str_format
  nlohmann_json::nlohmann_json)
# No precompiled header on purpose: the sources include only <ATen/core/Tensor.h> and per-op
# headers (~2 s to parse), and hf_config.cc no torch at all.
