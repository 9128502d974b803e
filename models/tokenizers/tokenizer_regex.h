// PCRE2 (UTF + UCP) regular expressions for tokenizer patterns. HF tokenizers compiles its
// patterns with Oniguruma; PCRE2 shares the syntax they use (look-ahead, \p{L}, (?i:...)),
// which std::regex lacks.
#ifndef VIPER_MODELS_TOKENIZERS_TOKENIZER_REGEX_H_
#define VIPER_MODELS_TOKENIZERS_TOKENIZER_REGEX_H_

#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace viper::models {

// A compiled pattern. Immutable after Compile, so one instance may be shared across threads
// (each call allocates its own match data).
class TokenizerRegex {
 public:
  // `pattern` is UTF-8. Errors name the pattern and PCRE2's message and offset.
  static absl::StatusOr<std::unique_ptr<TokenizerRegex>> Compile(absl::string_view pattern);
  // A pattern that matches `literal` verbatim.
  static absl::StatusOr<std::unique_ptr<TokenizerRegex>> Literal(absl::string_view literal);

  ~TokenizerRegex();
  TokenizerRegex(const TokenizerRegex&) = delete;
  TokenizerRegex& operator=(const TokenizerRegex&) = delete;

  // Non-overlapping, non-empty matches of the pattern in `text` (valid UTF-8), as byte
  // [begin, end) ranges, left to right.
  std::vector<std::pair<size_t, size_t>> FindAll(absl::string_view text) const;

  // `text` with every match replaced by `replacement` (taken literally).
  std::string ReplaceAll(absl::string_view text, absl::string_view replacement) const;

  // True when the pattern matches at exactly `pos` (anchored there).
  bool MatchesAt(absl::string_view text, size_t pos) const;

  const std::string& pattern() const { return pattern_; }

 private:
  struct Impl;
  TokenizerRegex(std::string pattern, std::unique_ptr<Impl> impl);

  std::string pattern_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace viper::models

#endif  // VIPER_MODELS_TOKENIZERS_TOKENIZER_REGEX_H_
