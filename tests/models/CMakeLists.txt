viper_test(safetensors_test SRCS safetensors_test.cc LIBS viper_models_formats)
viper_test(hf_config_test SRCS hf_config_test.cc LIBS viper_models_formats)
# Reference vocabularies come from tools/tokenizer-reference/unpack_vocabs.sh build/test_vocabs
# (or wherever VIPER_TEST_VOCABS points); the test fails, naming that command, when they are missing.
viper_test(tokenizer_test SRCS tokenizer_test.cc LIBS viper_models_tokenizers)
viper_test(llama_test SRCS llama_test.cc LIBS viper_models)
viper_test(action_scorer_test SRCS action_scorer_test.cc LIBS viper_models)
viper_test(peft_adapter_test SRCS peft_adapter_test.cc LIBS viper_models)
viper_test(generation_test SRCS generation_test.cc LIBS viper_models)
viper_test(florence2_test SRCS florence2_test.cc LIBS viper_models)
viper_test(integrated_gradients_test SRCS integrated_gradients_test.cc LIBS viper_models)
viper_test(value_head_test SRCS value_head_test.cc LIBS viper_models)
viper_test(flat_parameters_test SRCS flat_parameters_test.cc LIBS viper_models)
viper_test(hf_reference_test SRCS hf_reference_test.cc LIBS viper_models)
# The round-trip test runs tools/hf-reference/check_roundtrip.py with the venv's Python.
target_compile_definitions(hf_reference_test PRIVATE VIPER_PYTHON="${VIPER_PYTHON}")
viper_test(hf_reference_florence2_test SRCS hf_reference_florence2_test.cc LIBS viper_models)
