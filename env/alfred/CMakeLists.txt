# Real ALFWorld games (game.tw-pddl: alfred.pddl problem + 2.1.1 grammar) played by an engine of
# our own that reproduces ALFWorld's text engine step for step. Depends only on common.
add_library(viper_env_alfred alfred_game.cc game_library.cc goal.cc problem.cc sexpr.cc transcripts.cc)
target_include_directories(viper_env_alfred PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_env_alfred PUBLIC viper_common absl::status absl::statusor absl::strings
  absl::flat_hash_map absl::synchronization nlohmann_json::nlohmann_json)
