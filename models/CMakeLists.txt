# The model runtime: tensor files, tokenizers, the Llama/Mistral decoder with LoRA and a value
# head, the action scorer. No networking, no OpenCV: it also builds alone against a newer libtorch.
include(tensor_files.cmake)
include(tokenizers.cmake OPTIONAL)

add_library(viper_models
  action_scorer.cc
  attention.cc
  davit.cc
  device.cc
  florence2.cc
  florence2_config.cc
  flat_parameters.cc
  generation.cc
  integrated_gradients.cc
  kv_cache.cc
  llama.cc
  lora.cc
  peft_adapter.cc
  rope.cc
  value_head.cc
)
target_include_directories(viper_models PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_models PUBLIC viper_tensor_files ${TORCH_LIBRARIES}
  absl::status absl::statusor absl::strings nlohmann_json::nlohmann_json)
target_precompile_headers(viper_models PRIVATE <torch/torch.h>)
