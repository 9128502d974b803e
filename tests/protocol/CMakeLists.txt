viper_test(episode_codec_test SRCS episode_codec_test.cc LIBS viper_protocol)
