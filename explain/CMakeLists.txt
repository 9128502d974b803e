# Explanations: the attribution pipeline over the policy and the captioner (torch). localisation/
# holds the explanation's data and locates concepts in heatmaps (OpenCV only); report/ writes the
# HTML/JSON report.
add_subdirectory(localisation)
add_subdirectory(report)
add_library(viper_explain
  concepts.cc
  explainer.cc
  pixel_attribution.cc
  token_spans.cc
  word_attribution.cc
)
target_include_directories(viper_explain PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_explain PUBLIC viper_agent viper_explain_localisation
  viper_captioner_service_florence viper_captioner_service viper_models viper_env viper_common
  nlohmann_json::nlohmann_json)
viper_torch_pch(viper_explain)
