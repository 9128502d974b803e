viper_test(run_config_test SRCS run_config_test.cc LIBS viper_config)
