# The actor: its LearnerService client (EpisodeOutbox: batched, acknowledged episode delivery with
# retries; WeightWatcher: the weight stream reassembled into WeightSets) and the actor process
# (policy + environments + captioning client). Links the agent and the protocol, no training code.
add_library(viper_actor actor_process.cc learner_client.cc)
target_include_directories(viper_actor PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_actor PUBLIC viper_agent viper_protocol viper_config viper_captioner_service
  viper_env_service viper_common_grpc viper_common_metrics gRPC::grpc++
  absl::status absl::statusor absl::synchronization absl::time Threads::Threads)
viper_torch_pch(viper_actor)
