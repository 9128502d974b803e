# What every gRPC service and client shares: the bearer-token check, the printable-token check and
# the server start-up (listening port, message limits, channel arguments) and the client channels'
# reconnect and keepalive policy, and TLS (credentials from PEM files named by common/tls_options.h,
# and an OpenSSL probe that names why a handshake fails).
add_library(viper_common_grpc client_channel.cc grpc_auth.cc server_setup.cc tls.cc tls_probe.cc)
target_include_directories(viper_common_grpc PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_common_grpc PUBLIC absl::status absl::statusor absl::strings
  absl::str_format absl::time absl::synchronization gRPC::grpc++ viper_common OpenSSL::SSL)
