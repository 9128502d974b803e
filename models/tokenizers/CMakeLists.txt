# tokenizer.json (Hugging Face: BPE, WordLevel, pre-tokenizers, post-processors) and
# tokenizer.model (SentencePiece) tokenizers. No torch, gRPC or OpenCV.
# GLOBAL so that targets in other folders (tests/) can link the library statically.
if(NOT TARGET PkgConfig::VIPER_TOKENIZER_DEPS)
  find_package(PkgConfig REQUIRED)
  pkg_check_modules(VIPER_TOKENIZER_DEPS REQUIRED IMPORTED_TARGET GLOBAL libpcre2-8 sentencepiece)
endif()
add_library(viper_models_tokenizers
  bpe_model.cc
  hf_processors.cc
  hf_tokenizer.cc
  pretokenizer.cc
  sentencepiece_shim.cc
  sentencepiece_tokenizer.cc
  tokenizer.cc
  tokenizer_regex.cc
  tokenizer_text.cc
  wordlevel_builder.cc
)
target_include_directories(viper_models_tokenizers PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(viper_models_tokenizers
  PUBLIC
    absl::status absl::statusor absl::strings absl::str_format absl::synchronization
    absl::flat_hash_map absl::flat_hash_set nlohmann_json::nlohmann_json
  PRIVATE
    PkgConfig::VIPER_TOKENIZER_DEPS)
