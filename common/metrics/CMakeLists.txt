# Prometheus metrics registry and its HTTP exposition server (civetweb).
add_library(viper_common_metrics metrics.cc metrics_http_server.cc)
target_include_directories(viper_common_metrics PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_common_metrics PUBLIC
  absl::strings absl::str_format absl::synchronization absl::status absl::statusor
  absl::flat_hash_map civetweb::civetweb Threads::Threads)
