# The process supervisor of `viper cluster` (children of this binary, restarts, phased stop).
add_library(viper_supervisor process.cc supervisor.cc)
target_include_directories(viper_supervisor PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_supervisor PUBLIC viper_config viper_common absl::strings absl::str_format)
