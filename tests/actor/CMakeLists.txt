viper_test(learner_client_test SRCS learner_client_test.cc LIBS viper_actor)
