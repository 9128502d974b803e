# The run config (YAML) that `viper cluster`, the learner ranks and the actors all read, with its
# PPO and collective-backend sections. No training code.
add_library(viper_config collective_backend.cc run_config.cc)
target_include_directories(viper_config PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_config PUBLIC viper_env viper_models_core viper_common yaml-cpp
  nlohmann_json::nlohmann_json absl::status absl::statusor absl::strings)
