# libprotobuf.so ahead of libsentencepiece.so in NEEDED: see tests/agent/CMakeLists.txt.
viper_test(learner_client_test SRCS learner_client_test.cc
  LIBS -Wl,--no-as-needed protobuf::libprotobuf -Wl,--as-needed viper_actor viper_learner_service)
