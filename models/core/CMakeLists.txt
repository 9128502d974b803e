# Building blocks both model families share: attention (SDPA, masks), the KV cache, layer norm,
# device/dtype parsing and flat parameter vectors.
add_library(viper_models_core attention.cc device.cc flat_parameters.cc kv_cache.cc)
target_include_directories(viper_models_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_models_core PUBLIC viper::torch absl::status absl::statusor absl::strings)
viper_torch_pch(viper_models_core)
