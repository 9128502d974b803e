# Shared vocabulary of every module (namespace viper): flags, file I/O (durable writes, fsync, locks,
# CRC-32C), hashing, a parallel runner, process statistics, Status macros, numeric range predicates
# (validation.h), the TLS settings and their config section (tls_options.h). Its subfolders: metrics/ (Prometheus) and grpc/ (auth, server start-up).
add_library(viper_common
  cli_args.cc
  file_io.cc
  hash.cc
  parallel_runner.cc
  proc_stats.cc
  tls_options.cc
)
target_include_directories(viper_common PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_common PUBLIC
  absl::status absl::statusor absl::strings absl::str_format absl::synchronization
  absl::flat_hash_map absl::time
  OpenSSL::Crypto Threads::Threads yaml-cpp)
add_subdirectory(metrics)
add_subdirectory(grpc)
