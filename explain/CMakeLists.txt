# Explanations (issue 6): localising concepts from heatmaps (OpenCV only), the HTML/JSON report,
# and the attribution pipeline over the policy and the captioner (torch).
add_library(viper_explain_localisation localisation.cc)
target_include_directories(viper_explain_localisation PUBLIC ${PROJECT_SOURCE_DIR} ${OpenCV_INCLUDE_DIRS})
target_link_libraries(viper_explain_localisation PUBLIC viper_common opencv_core opencv_imgproc
  absl::status absl::statusor)

add_library(viper_explain_report report.cc)
target_include_directories(viper_explain_report PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_explain_report PUBLIC viper_explain_localisation viper_env viper_common
  nlohmann_json::nlohmann_json absl::strings)

add_library(viper_explain
  concepts.cc
  explainer.cc
  pixel_attribution.cc
  token_spans.cc
  word_attribution.cc
)
target_include_directories(viper_explain PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_explain PUBLIC viper_agent viper_explain_localisation viper_florence_captioner viper_captioner_service
  viper_models viper_env viper_common nlohmann_json::nlohmann_json)
target_precompile_headers(viper_explain PRIVATE <torch/torch.h>)
