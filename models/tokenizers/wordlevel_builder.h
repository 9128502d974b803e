// Writes WordLevel tokenizer.json files from a word list, for small policies whose vocabulary
// is a fixed set of words. The file loads in HF tokenizers (Rust / Python) and LoadTokenizer.
#ifndef VIPER_MODELS_TOKENIZERS_WORDLEVEL_BUILDER_H_
#define VIPER_MODELS_TOKENIZERS_WORDLEVEL_BUILDER_H_

#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace viper::models {

// Ids 0..3 in this order; words follow from id 4.
struct WordLevelSpecialTokens {
  std::string pad = "<pad>";
  std::string bos = "<s>";
  std::string eos = "</s>";
  std::string unk = "<unk>";
};

// The tokenizer.json text: model WordLevel (unk_token = specials.unk), pre_tokenizer
// WhitespaceSplit, TemplateProcessing that puts BOS first, the four specials as special added
// tokens, no decoder (decode joins words with spaces). Words keep their order; repeats are
// dropped. Errors (InvalidArgument) name the offending word: empty, containing whitespace,
// invalid UTF-8, or equal to a special token.
absl::StatusOr<std::string> BuildWordLevelTokenizerJson(
    const std::vector<std::string>& words, const WordLevelSpecialTokens& specials = {});

// Builds as above and writes it to `path` (parent folders are created).
absl::Status WriteWordLevelTokenizerJson(const std::string& path,
                                         const std::vector<std::string>& words,
                                         const WordLevelSpecialTokens& specials = {});

}  // namespace viper::models

#endif  // VIPER_MODELS_TOKENIZERS_WORDLEVEL_BUILDER_H_
