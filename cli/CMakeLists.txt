add_executable(viper
  main.cc
  common_flags.cc
  env_commands.cc
  expert_command.cc
  bench_commands.cc
  bench_scorer.cc
  bench_florence.cc
  env_serve_command.cc
  caption_load_test.cc
  captioner_commands.cc
  captioner_serve_bench.cc
  agent_commands.cc
  run_commands.cc
  bench_system.cc
  explain_command.cc
)
target_link_libraries(viper PRIVATE -Wl,--no-as-needed protobuf::libprotobuf -Wl,--as-needed viper_actor viper_agent viper_learner_training viper_models viper_env viper_env_service viper_captioner_service viper_florence_captioner viper_common viper_explain viper_explain_report nlohmann_json::nlohmann_json)
