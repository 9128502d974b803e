# What every `viper` subcommand (and bench/) shares: parse-or-exit, exit codes, common flags.
add_library(viper_cli_flags command_flags.cc)
target_include_directories(viper_cli_flags PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_cli_flags PUBLIC viper_captioner_service viper_env viper_common viper::torch)
