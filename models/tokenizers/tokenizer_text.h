// UTF-8 and byte-level helpers shared by the tokenizer implementations.
#ifndef VIPER_MODELS_TOKENIZERS_TOKENIZER_TEXT_H_
#define VIPER_MODELS_TOKENIZERS_TOKENIZER_TEXT_H_

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "absl/strings/string_view.h"

namespace viper::models {

// Appends the UTF-8 encoding of `cp` to `out`.
void AppendUtf8(char32_t cp, std::string* out);

// Length in bytes of the UTF-8 sequence starting at text[pos], or 0 if it is not a valid
// (shortest-form, non-surrogate) sequence.
int Utf8SequenceLength(absl::string_view text, size_t pos);

// Decodes the code point at text[pos] (which must start a valid sequence).
char32_t DecodeUtf8At(absl::string_view text, size_t pos, int* len);

// Returns `text` with invalid UTF-8 replaced by U+FFFD, one per maximal invalid subpart as
// Rust's from_utf8_lossy and Python's errors="replace" do. Valid input comes back unchanged.
std::string SanitizeUtf8(absl::string_view text);

// Splits `text` (valid UTF-8) into its code point substrings.
std::vector<absl::string_view> SplitUtf8Chars(absl::string_view text);

// Rust's char::is_whitespace (Unicode White_Space).
bool IsUnicodeWhitespace(char32_t cp);

// GPT-2's reversible byte -> printable code point table used by ByteLevel pre-tokenizers and
// decoders: printable Latin-1 bytes map to themselves, the rest to U+0100 upwards.
const std::array<char32_t, 256>& ByteToUnicode();

// Inverse of ByteToUnicode; -1 for code points outside the alphabet.
int UnicodeToByte(char32_t cp);

// Maps every byte of `text` to its byte-level code point, UTF-8 encoded.
std::string ByteLevelEncode(absl::string_view text);

}  // namespace viper::models

#endif  // VIPER_MODELS_TOKENIZERS_TOKENIZER_TEXT_H_
