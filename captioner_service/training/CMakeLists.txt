# The tiny Florence-2 captioner trained on the household environment's frames: the frame and
# description dataset, and the trainer.
add_library(viper_captioner_service_training caption_dataset.cc captioner_trainer.cc)
target_include_directories(viper_captioner_service_training PUBLIC ${PROJECT_SOURCE_DIR} ${OpenCV_INCLUDE_DIRS})
target_link_libraries(viper_captioner_service_training PUBLIC viper_captioner_service_florence viper_env
  viper_models_florence2 viper_models_core viper_models_tokenizers viper_common opencv_core opencv_imgproc
  nlohmann_json::nlohmann_json)
viper_torch_pch(viper_captioner_service_training)
