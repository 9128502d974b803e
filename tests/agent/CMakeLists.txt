# libprotobuf.so must come before libsentencepiece.so (via viper_models_tokenizers) in the binary's
# NEEDED list: sentencepiece carries its own copy of protobuf-lite internals, and when it wins the
# symbol lookup the binary crashes in protobuf's static initialisers before main() (gtest
# discovery segfaults). --no-as-needed keeps the entry although the test itself uses no protobuf.
set(VIPER_AGENT_TEST_LIBS -Wl,--no-as-needed protobuf::libprotobuf -Wl,--as-needed viper_agent)
viper_test(prompt_test SRCS prompt_test.cc LIBS ${VIPER_AGENT_TEST_LIBS})
viper_test(policy_test SRCS policy_test.cc LIBS ${VIPER_AGENT_TEST_LIBS})
viper_test(episode_runner_test SRCS episode_runner_test.cc LIBS ${VIPER_AGENT_TEST_LIBS})
