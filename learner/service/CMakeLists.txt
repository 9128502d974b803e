# The learner's server side, torch-free (env only for its closed set of task types): the durable deduplicating episode intake (WAL), the
# weight publisher and the LearnerService gRPC server.
add_library(viper_learner_service episode_intake.cc learner_server.cc lockstep_batch.cc
  weight_broadcast.cc weight_publisher.cc)
target_include_directories(viper_learner_service PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_learner_service PUBLIC viper_env viper_protocol viper_proto viper_common_grpc
  viper_common_metrics viper_common gRPC::grpc++ absl::status absl::statusor absl::strings
  absl::str_format absl::synchronization absl::time absl::flat_hash_set absl::hash Threads::Threads)
