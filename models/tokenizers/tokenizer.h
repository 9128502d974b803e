// Text <-> token ids for the LLMs VIPER runs: Hugging Face tokenizer.json files (GPT-2, BART,
// Llama-3, WordLevel) and SentencePiece tokenizer.model files (Mistral).
#ifndef VIPER_MODELS_TOKENIZERS_TOKENIZER_H_
#define VIPER_MODELS_TOKENIZERS_TOKENIZER_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace viper::models {

// Implementations are immutable after loading; every method is safe to call from many threads.
class Tokenizer {
 public:
  virtual ~Tokenizer() = default;

  // Ids of `text` (UTF-8; invalid bytes are read as U+FFFD). add_special_tokens applies the
  // file's post-processor (Llama-3: <|begin_of_text|> first; BART: <s> ... </s>) or, for
  // SentencePiece, a leading BOS id. Special-token strings inside `text` map to their ids
  // (tokenizer.json) or to plain text (SentencePiece, as libsentencepiece reads them).
  virtual std::vector<int32_t> Encode(absl::string_view text, bool add_special_tokens) const = 0;

  // Text of `ids`; skip_special_tokens drops special tokens (BOS/EOS/pad, ...). Unknown ids
  // are skipped. Bytes that do not form UTF-8 become U+FFFD.
  virtual std::string Decode(const std::vector<int32_t>& ids, bool skip_special_tokens) const = 0;

  // The token string of `id` in the file's own alphabet ("Ġworld", "▁the"); "" if unknown.
  virtual std::string IdToToken(int32_t id) const = 0;
  // -1 when `token` is not in the vocabulary.
  virtual int32_t TokenToId(absl::string_view token) const = 0;
  // One past the largest id (e.g. 128256 for Llama-3, 50257 for GPT-2, 32000 for Mistral).
  virtual int32_t vocab_size() const = 0;

  // -1 when the tokenizer has none.
  virtual int32_t bos_id() const = 0;
  virtual int32_t eos_id() const = 0;
  virtual int32_t pad_id() const = 0;
};

// Loads a tokenizer from a file or a model folder. A folder is searched for tokenizer.json
// (preferred, as transformers' fast tokenizers do) and then tokenizer.model. A file is read as
// tokenizer.json when its name ends in ".json" and as a SentencePiece model otherwise.
// Errors name the path and, for malformed files, the offending field.
absl::StatusOr<std::unique_ptr<Tokenizer>> LoadTokenizer(const std::string& path_or_folder);

}  // namespace viper::models

#endif  // VIPER_MODELS_TOKENIZERS_TOKENIZER_H_
