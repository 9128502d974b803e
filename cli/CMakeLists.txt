# The `viper` binary: one entry point per subcommand (main.cc lists them).
add_subdirectory(flags)
add_executable(viper
  main.cc
  agent_commands.cc
  captioner_commands.cc
  captioner_serve_command.cc
  curves_command.cc
  env_commands.cc
  env_diff_command.cc
  env_export_command.cc
  env_scene_stats_command.cc
  env_serve_command.cc
  expert_command.cc
  explain_command.cc
  health_command.cc
  run_commands.cc
)
target_link_libraries(viper PRIVATE -Wl,--no-as-needed protobuf::libprotobuf -Wl,--as-needed viper_bench
  viper_supervisor viper_cli_flags viper_actor viper_agent viper_learner viper_models viper_env viper_env_alfred viper_env_generated viper_env_service
  viper_captioner_service viper_captioner_service_florence viper_captioner_service_training viper_common
  viper_explain viper_explain_report nlohmann_json::nlohmann_json)
viper_torch_pch(viper)
