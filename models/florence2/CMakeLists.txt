# Florence-2: its config.json, the DaViT vision tower and the BART encoder-decoder.
add_library(viper_models_florence2 davit.cc florence2.cc florence2_config.cc)
target_include_directories(viper_models_florence2 PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_models_florence2 PUBLIC viper_models_core viper_models_formats viper_models_generation
  viper::torch absl::status absl::statusor absl::strings nlohmann_json::nlohmann_json)
viper_torch_pch(viper_models_florence2)
