# Tokenizer tests. Reference vocabularies come from
#   tools/tokenizer-reference/unpack_vocabs.sh build/test_vocabs
# (or wherever VIPER_TEST_VOCABS points); the test fails, naming that command, when they are missing.
viper_test(tokenizer_test SRCS ${CMAKE_CURRENT_LIST_DIR}/tokenizer_test.cc LIBS viper_tokenizers)
