// Mapping byte ranges of a text to the token positions that cover them, for tokenizers that do
// not report offsets: the boundaries come from tokenising the text's prefixes, which is exact for
// the whitespace-delimited tokenizers in use (WordLevel, byte-level BPE, SentencePiece "▁").
#pragma once

#include <cstddef>
#include <cstdint>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "models/tokenizers/tokenizer.h"

namespace viper::explain {

struct ByteSpan {
  size_t begin = 0, end = 0;
};
struct TokenRange {
  int begin = 0, end = 0;  // [begin, end) into the plain (no special tokens) encoding of the text
};

// Maximal runs of non-blank bytes.
std::vector<ByteSpan> SplitWords(absl::string_view text);

// Token ranges of `spans` (ascending, non-overlapping, inside `text`) in `tokenizer.Encode(text,
// false)`. A span's first token is the first one not fully produced by the text before it; its
// end is where the prefix up to the span's end stops agreeing with the full encoding. Pieces
// shared by two spans go to the first. Errors name a span outside the text or out of order.
absl::StatusOr<std::vector<TokenRange>> TokenRangesOf(const models::Tokenizer& tokenizer,
                                                      absl::string_view text,
                                                      const std::vector<ByteSpan>& spans);

}  // namespace viper::explain
