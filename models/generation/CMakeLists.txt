# Decoding: greedy and beam search with repetition penalty and no-repeat n-grams (transformers' semantics).
add_library(viper_models_generation generation.cc)
target_include_directories(viper_models_generation PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_models_generation PUBLIC viper::torch absl::status absl::statusor absl::strings)
viper_torch_pch(viper_models_generation)
