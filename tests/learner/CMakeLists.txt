# --- viper_rl_protocol tests ---------------------------------------------------------------------
viper_test(episode_codec_test SRCS episode_codec_test.cc LIBS viper_rl_protocol)
viper_test(episode_intake_test SRCS episode_intake_test.cc LIBS viper_rl_protocol)
viper_test(learner_server_test SRCS learner_server_test.cc LIBS viper_rl_protocol)
# --- end viper_rl_protocol tests -----------------------------------------------------------------
