# What every gRPC service and client shares: the bearer-token check.
add_library(viper_common_grpc grpc_auth.cc)
target_include_directories(viper_common_grpc PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_common_grpc PUBLIC absl::status absl::strings gRPC::grpc++)
