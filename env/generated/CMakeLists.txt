# The built-in generator's games in ALFWorld's file format (game.tw-pddl + traj_data.json), so
# ALFWorld's own engine can play them and the built-in engine reads them as it reads real games.
add_library(viper_env_generated alfred_problem.cc export.cc)
target_include_directories(viper_env_generated PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_env_generated PUBLIC viper_env viper_env_alfred absl::status
  absl::statusor absl::strings absl::str_format nlohmann_json::nlohmann_json)
