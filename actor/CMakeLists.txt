# --- viper_actor_client: actor side of LearnerService (no torch) ---------------------------------
# EpisodeOutbox (batched, acknowledged episode delivery with retries) and WeightWatcher (the
# WatchWeights stream reassembled into WeightSets).
add_library(viper_actor_client
  learner_client.cc
)
target_include_directories(viper_actor_client PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_actor_client PUBLIC viper_rl_protocol viper_grpc_auth gRPC::grpc++
  absl::status absl::statusor absl::synchronization absl::time Threads::Threads)
# --- end viper_actor_client ----------------------------------------------------------------------
