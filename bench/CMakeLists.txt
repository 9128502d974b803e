# The benchmarks behind `viper bench ...` (each prints JSON).
add_library(viper_bench
  bench_alfred.cc
  bench_captioner.cc
  bench_commands.cc
  bench_florence.cc
  bench_intake.cc
  bench_scorer.cc
  bench_system.cc
  caption_load_test.cc
  mistral_lora.cc
)
target_include_directories(viper_bench PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_bench PUBLIC viper_cli_flags viper_supervisor viper_learner viper_agent
  viper_captioner_service_training viper_captioner_service_florence viper_captioner_service viper_models
  viper_env_service viper_env_alfred viper_env viper_common nlohmann_json::nlohmann_json)
viper_torch_pch(viper_bench)
