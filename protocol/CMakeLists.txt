# The actor <-> learner wire protocol (torch-free): episodes and their validation, the episode
# codec (proto <-> structs), and weight sets cut into chunks and reassembled. Actors and the
# learner both depend on it; it depends on nothing of theirs.
add_library(viper_protocol episode_codec.cc weight_chunks.cc)
target_include_directories(viper_protocol PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_protocol PUBLIC viper_proto absl::status absl::statusor absl::strings
  absl::str_format absl::flat_hash_set)
