# The model runtime, one library per concern; no networking, no OpenCV.
#   formats/     safetensors and Hugging Face config.json
#   tokenizers/  tokenizer.json (BPE, WordLevel) and SentencePiece tokenizer.model (no torch)
#   core/        what both model families share: attention, KV cache, layer norm, devices, flat parameters
#   generation/  greedy and beam search with repetition penalty and no-repeat n-grams
#   attribution/ integrated gradients
#   lm/          Llama/Mistral decoder, LoRA and PEFT adapters, RoPE, value head, action scorer
#   florence2/   Florence-2: DaViT vision tower and the BART encoder-decoder
add_subdirectory(formats)
add_subdirectory(tokenizers)
add_subdirectory(core)
add_subdirectory(generation)
add_subdirectory(attribution)
add_subdirectory(lm)
add_subdirectory(florence2)
# Everything above, for the modules that use the models as a whole.
add_library(viper_models INTERFACE)
target_link_libraries(viper_models INTERFACE viper_models_formats viper_models_tokenizers viper_models_core
  viper_models_generation viper_models_attribution viper_models_lm viper_models_florence2)
