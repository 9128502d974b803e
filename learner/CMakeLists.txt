# --- viper_rl_protocol: the torch-free gRPC layer between actors and learner --------------------
# Episode codec and validation, weight chunking, the durable deduplicating episode intake (WAL),
# the weight publisher and the LearnerService server. No torch here: actors link the client side
# of this without the training code.
add_library(viper_rl_protocol
  episode_codec.cc
  episode_intake.cc
  learner_server.cc
  weight_chunks.cc
  weight_publisher.cc
)
target_include_directories(viper_rl_protocol PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_rl_protocol PUBLIC viper_proto viper_grpc_auth viper_metrics
  gRPC::grpc++ absl::status absl::statusor absl::strings absl::str_format absl::synchronization
  absl::time absl::flat_hash_set absl::hash Threads::Threads)
# --- end viper_rl_protocol -----------------------------------------------------------------------
