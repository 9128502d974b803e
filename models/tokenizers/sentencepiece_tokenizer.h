// Tokenizer for SentencePiece tokenizer.model files (Mistral, Llama-2) via libsentencepiece.
#ifndef VIPER_MODELS_TOKENIZERS_SENTENCEPIECE_TOKENIZER_H_
#define VIPER_MODELS_TOKENIZERS_SENTENCEPIECE_TOKENIZER_H_

#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "models/tokenizers/sentencepiece_shim.h"
#include "models/tokenizers/tokenizer.h"

namespace viper::models {

class SentencePieceTokenizer : public Tokenizer {
 public:
  static absl::StatusOr<std::unique_ptr<SentencePieceTokenizer>> FromFile(const std::string& path);
  // `serialized` is the ModelProto bytes; `name` labels errors.
  static absl::StatusOr<std::unique_ptr<SentencePieceTokenizer>> FromSerialized(
      absl::string_view serialized, const std::string& name);

  // add_special_tokens puts the BOS id first (no EOS), as HF's LlamaTokenizer does.
  std::vector<int32_t> Encode(absl::string_view text, bool add_special_tokens) const override;
  // Control pieces (<s>, </s>) print as their text unless skipped (libsentencepiece alone
  // would drop them).
  std::string Decode(const std::vector<int32_t>& ids, bool skip_special_tokens) const override;
  std::string IdToToken(int32_t id) const override;
  int32_t TokenToId(absl::string_view token) const override;
  int32_t vocab_size() const override { return sp_->size(); }
  int32_t bos_id() const override { return sp_->bos_id(); }
  int32_t eos_id() const override { return sp_->eos_id(); }
  int32_t pad_id() const override { return sp_->pad_id(); }

 private:
  explicit SentencePieceTokenizer(std::unique_ptr<spm::Processor> sp) : sp_(std::move(sp)) {}
  std::unique_ptr<spm::Processor> sp_;
};

}  // namespace viper::models

#endif  // VIPER_MODELS_TOKENIZERS_SENTENCEPIECE_TOKENIZER_H_
