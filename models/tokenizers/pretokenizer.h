// HF tokenizers normalizers and pre-tokenizers: the steps that turn a text section into the
// words the model sees. Each is built from its tokenizer.json object; unknown kinds are
// absl::UnimplementedError naming the kind and the file.
#ifndef VIPER_MODELS_TOKENIZERS_PRETOKENIZER_H_
#define VIPER_MODELS_TOKENIZERS_PRETOKENIZER_H_

#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "models/tokenizers/hf_json.h"
#include "nlohmann/json.hpp"

namespace viper::models {

class TokenizerRegex;

// {"String": "..."} or {"Regex": "..."}, as Split, Replace and the decoders spell patterns.
absl::StatusOr<std::unique_ptr<TokenizerRegex>> ParsePattern(const nlohmann::json& j, const JsonLoc& loc);

class Normalizer {
 public:
  virtual ~Normalizer() = default;
  // Returns the normalized form of one text section (valid UTF-8).
  virtual std::string Normalize(std::string text) const = 0;
};

// Supports Sequence, Replace (String or Regex), Prepend, Strip. Null JSON -> nullptr.
absl::StatusOr<std::unique_ptr<Normalizer>> ParseNormalizer(const nlohmann::json& j,
                                                            const JsonLoc& loc);

// Where a section sits in the input; Metaspace's prepend_scheme "first" needs it.
struct SectionInfo {
  bool first = true;  // The section starts at offset 0 of the original text.
};

class PreTokenizer {
 public:
  virtual ~PreTokenizer() = default;
  // Splits every word of `words` further (or rewrites it), in place.
  virtual void PreTokenize(const SectionInfo& section, std::vector<std::string>* words) const = 0;
};

// Supports ByteLevel, Split, Whitespace, WhitespaceSplit, Metaspace, Digits, Sequence.
// Null JSON -> nullptr.
absl::StatusOr<std::unique_ptr<PreTokenizer>> ParsePreTokenizer(const nlohmann::json& j,
                                                                const JsonLoc& loc);

// GPT-2's pre-tokenization regex, used by ByteLevel with use_regex.
inline constexpr absl::string_view kGpt2SplitPattern =
    R"('s|'t|'re|'ve|'m|'ll|'d| ?\p{L}+| ?\p{N}+| ?[^\s\p{L}\p{N}]+|\s+(?!\S)|\s+)";

}  // namespace viper::models

#endif  // VIPER_MODELS_TOKENIZERS_PRETOKENIZER_H_
