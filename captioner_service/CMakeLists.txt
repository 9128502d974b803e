# CaptionerService: the batching gRPC server around a Captioner, its client library, and a fake
# captioner for tests and load tests. No torch here: the Florence-2 captioner (florence/) is
# handed to the server as a std::shared_ptr<Captioner>; training/ trains the tiny one.
add_library(viper_captioner_service
  caption_client.cc
  caption_server.cc
  fake_captioner.cc
  image_input.cc
)
target_include_directories(viper_captioner_service PUBLIC ${PROJECT_SOURCE_DIR} ${OpenCV_INCLUDE_DIRS})
target_link_libraries(viper_captioner_service PUBLIC viper_proto viper_common_metrics viper_common_grpc
  viper_common opencv_core opencv_imgcodecs gRPC::grpc++
  absl::flat_hash_map absl::synchronization absl::time absl::status absl::statusor absl::strings
  absl::str_format)
add_subdirectory(florence)
add_subdirectory(training)
