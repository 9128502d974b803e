# Integrated gradients (Captum's semantics: Gauss-Legendre or Riemann steps, a baseline).
add_library(viper_models_attribution integrated_gradients.cc)
target_include_directories(viper_models_attribution PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_models_attribution PUBLIC viper::torch absl::status absl::statusor absl::strings)
viper_torch_pch(viper_models_attribution)
