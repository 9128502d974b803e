# EnvService (gRPC: sessions x slots, batched Reset/Step) and the batched env API over local or
# remote environments; kept out of viper_env so that the engine stays free of gRPC.
add_library(viper_env_service env_batch.cc env_service.cc env_source.cc game_source.cc real_game_batch.cc real_game_view.cc remote_env.cc)
target_compile_definitions(viper_env_service PRIVATE VIPER_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
target_include_directories(viper_env_service PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_env_service PUBLIC viper_env viper_env_alfred viper_env_generated viper_proto viper_common_grpc gRPC::grpc++
  absl::flat_hash_map absl::synchronization absl::time)
