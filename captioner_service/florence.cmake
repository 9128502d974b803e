# Florence-2 as the service's Captioner, its image processor, the household-frame dataset and the
# tiny-captioner trainer (torch + OpenCV + env). Included from the top-level CMakeLists.txt.
add_library(viper_florence_captioner
  ${CMAKE_CURRENT_LIST_DIR}/bicubic_resample.cc
  ${CMAKE_CURRENT_LIST_DIR}/caption_dataset.cc
  ${CMAKE_CURRENT_LIST_DIR}/captioner_trainer.cc
  ${CMAKE_CURRENT_LIST_DIR}/florence_captioner.cc
  ${CMAKE_CURRENT_LIST_DIR}/image_processor.cc
)
target_include_directories(viper_florence_captioner PUBLIC ${PROJECT_SOURCE_DIR} ${OpenCV_INCLUDE_DIRS})
target_link_libraries(viper_florence_captioner PUBLIC viper_models viper_tokenizers viper_env viper_common
  opencv_core opencv_imgproc nlohmann_json::nlohmann_json)
target_precompile_headers(viper_florence_captioner PRIVATE <torch/torch.h>)
