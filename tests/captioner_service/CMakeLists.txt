viper_test(caption_units_test SRCS caption_units_test.cc LIBS viper_captioner_service)
viper_test(caption_server_test SRCS caption_server_test.cc LIBS viper_captioner_service)
viper_test(caption_client_test SRCS caption_client_test.cc LIBS viper_captioner_service)
# protobuf before sentencepiece in NEEDED (see tests/agent/CMakeLists.txt).
viper_test(captioner_trainer_test SRCS captioner_trainer_test.cc LIBS -Wl,--no-as-needed protobuf::libprotobuf -Wl,--as-needed viper_captioner_service_training)
viper_test(image_processor_test SRCS image_processor_test.cc LIBS -Wl,--no-as-needed protobuf::libprotobuf -Wl,--as-needed viper_captioner_service_florence)
