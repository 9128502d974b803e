# Florence-2 as the service's Captioner: the model folder, its image processor (bicubic resize,
# normalisation) and the captioning prompt (torch + OpenCV).
add_library(viper_captioner_service_florence bicubic_resample.cc florence_captioner.cc image_processor.cc)
target_include_directories(viper_captioner_service_florence PUBLIC ${PROJECT_SOURCE_DIR} ${OpenCV_INCLUDE_DIRS})
target_link_libraries(viper_captioner_service_florence PUBLIC viper_captioner_service viper_models_florence2
  viper_models_generation viper_models_tokenizers viper_common opencv_core opencv_imgproc
  nlohmann_json::nlohmann_json)
viper_torch_pch(viper_captioner_service_florence)
