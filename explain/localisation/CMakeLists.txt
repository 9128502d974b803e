add_library(viper_explain_localisation localisation.cc)
target_include_directories(viper_explain_localisation PUBLIC ${PROJECT_SOURCE_DIR} ${OpenCV_INCLUDE_DIRS})
target_link_libraries(viper_explain_localisation PUBLIC viper_common opencv_core opencv_imgproc
  absl::status absl::statusor)
