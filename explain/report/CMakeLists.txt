add_library(viper_explain_report report.cc)
target_include_directories(viper_explain_report PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_explain_report PUBLIC viper_explain_localisation viper_env viper_common
  nlohmann_json::nlohmann_json absl::strings)
