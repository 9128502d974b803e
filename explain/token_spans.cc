#include "explain/token_spans.h"

#include <algorithm>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"

namespace viper::explain {

namespace {

// Length of the common prefix of `a` and `b`.
int CommonPrefix(const std::vector<int32_t>& a, const std::vector<int32_t>& b) {
  const size_t n = std::min(a.size(), b.size());
  size_t i = 0;
  while (i < n && a[i] == b[i]) ++i;
  return static_cast<int>(i);
}

}  // namespace

std::vector<ByteSpan> SplitWords(absl::string_view text) {
  std::vector<ByteSpan> words;
  size_t i = 0;
  while (i < text.size()) {
    while (i < text.size() && absl::ascii_isspace(static_cast<unsigned char>(text[i]))) ++i;
    const size_t begin = i;
    while (i < text.size() && !absl::ascii_isspace(static_cast<unsigned char>(text[i]))) ++i;
    if (i > begin) words.push_back({begin, i});
  }
  return words;
}

absl::StatusOr<std::vector<TokenRange>> TokenRangesOf(const models::Tokenizer& tokenizer,
                                                      absl::string_view text,
                                                      const std::vector<ByteSpan>& spans) {
  const std::vector<int32_t> full = tokenizer.Encode(text, /*add_special_tokens=*/false);
  std::vector<TokenRange> ranges;
  size_t last_end = 0;
  int token_floor = 0;
  for (size_t i = 0; i < spans.size(); ++i) {
    const ByteSpan& s = spans[i];
    if (s.begin > s.end || s.end > text.size() || s.begin < last_end) {
      return absl::InvalidArgumentError(absl::StrCat("span ", i, " [", s.begin, ", ", s.end,
                                                     ") is outside the text of ", text.size(),
                                                     " bytes or before the previous span"));
    }
    last_end = s.end;
    const absl::string_view before = absl::StripTrailingAsciiWhitespace(text.substr(0, s.begin));
    const int begin = std::max(token_floor, CommonPrefix(tokenizer.Encode(before, false), full));
    const int end =
        std::max(begin, CommonPrefix(tokenizer.Encode(text.substr(0, s.end), false), full));
    ranges.push_back({begin, end});
    token_floor = end;
  }
  return ranges;
}

}  // namespace viper::explain
