#include "models/tokenizers/tokenizer_regex.h"

#define PCRE2_CODE_UNIT_WIDTH 8
#include <pcre2.h>

#include "absl/strings/str_cat.h"

namespace viper::models {

struct TokenizerRegex::Impl {
  pcre2_code* code = nullptr;
  bool jit = false;
  ~Impl() { pcre2_code_free(code); }
};

TokenizerRegex::TokenizerRegex(std::string pattern, std::unique_ptr<Impl> impl)
    : pattern_(std::move(pattern)), impl_(std::move(impl)) {}

TokenizerRegex::~TokenizerRegex() = default;

absl::StatusOr<std::unique_ptr<TokenizerRegex>> TokenizerRegex::Compile(absl::string_view pattern) {
  int error = 0;
  PCRE2_SIZE offset = 0;
  auto impl = std::make_unique<Impl>();
  impl->code = pcre2_compile(reinterpret_cast<PCRE2_SPTR>(pattern.data()), pattern.size(),
                             PCRE2_UTF | PCRE2_UCP, &error, &offset, nullptr);
  if (impl->code == nullptr) {
    PCRE2_UCHAR message[256];
    pcre2_get_error_message(error, message, sizeof(message));
    return absl::InvalidArgumentError(absl::StrCat("bad regex \"", pattern, "\" at offset ", offset,
                                                   ": ", reinterpret_cast<const char*>(message)));
  }
  // JIT is an optimisation only; the interpreter is the fallback when it is unavailable.
  impl->jit = pcre2_jit_compile(impl->code, PCRE2_JIT_COMPLETE) == 0;
  return std::unique_ptr<TokenizerRegex>(new TokenizerRegex(std::string(pattern), std::move(impl)));
}

absl::StatusOr<std::unique_ptr<TokenizerRegex>> TokenizerRegex::Literal(absl::string_view literal) {
  // \Q...\E quotes everything except a literal "\E", which is spliced in separately.
  std::string quoted = "\\Q";
  for (size_t i = 0; i < literal.size(); ++i) {
    if (literal.substr(i, 2) == "\\E") {
      absl::StrAppend(&quoted, "\\E\\\\E\\Q");
      ++i;
    } else {
      quoted.push_back(literal[i]);
    }
  }
  quoted += "\\E";
  return Compile(quoted);
}

namespace {

// One match attempt; falls back from JIT to the interpreter when the JIT stack runs out on
// very long inputs. Returns the pcre2_match result code.
int MatchOnce(pcre2_code* code, bool jit, absl::string_view text, size_t start, uint32_t options,
              pcre2_match_data* data) {
  const auto* subject = reinterpret_cast<PCRE2_SPTR>(text.data());
  int rc = pcre2_match(code, subject, text.size(), start, options | (jit ? 0 : PCRE2_NO_JIT), data,
                       nullptr);
  if (jit && rc == PCRE2_ERROR_JIT_STACKLIMIT) {
    rc = pcre2_match(code, subject, text.size(), start, options | PCRE2_NO_JIT, data, nullptr);
  }
  return rc;
}

size_t NextCharBoundary(absl::string_view text, size_t pos) {
  ++pos;
  while (pos < text.size() && (static_cast<unsigned char>(text[pos]) & 0xC0) == 0x80) ++pos;
  return pos;
}

}  // namespace

std::vector<std::pair<size_t, size_t>> TokenizerRegex::FindAll(absl::string_view text) const {
  std::vector<std::pair<size_t, size_t>> matches;
  pcre2_match_data* data = pcre2_match_data_create_from_pattern(impl_->code, nullptr);
  size_t start = 0;
  // Callers pass validated UTF-8, so PCRE2 need not re-check it on every call.
  while (start <= text.size()) {
    const int rc = MatchOnce(impl_->code, impl_->jit, text, start, PCRE2_NO_UTF_CHECK, data);
    if (rc < 0) break;  // PCRE2_ERROR_NOMATCH, or a limit: no further matches.
    const PCRE2_SIZE* ovector = pcre2_get_ovector_pointer(data);
    const size_t begin = ovector[0], end = ovector[1];
    if (end > begin) {
      matches.emplace_back(begin, end);
      start = end;
    } else {
      if (begin >= text.size()) break;
      start = NextCharBoundary(text, begin);  // Skip empty matches, as Oniguruma's iterator does.
    }
  }
  pcre2_match_data_free(data);
  return matches;
}

std::string TokenizerRegex::ReplaceAll(absl::string_view text,
                                       absl::string_view replacement) const {
  std::string out;
  size_t last = 0;
  for (const auto& [begin, end] : FindAll(text)) {
    out.append(text.data() + last, begin - last);
    out.append(replacement.data(), replacement.size());
    last = end;
  }
  out.append(text.data() + last, text.size() - last);
  return out;
}

bool TokenizerRegex::MatchesAt(absl::string_view text, size_t pos) const {
  pcre2_match_data* data = pcre2_match_data_create_from_pattern(impl_->code, nullptr);
  const int rc =
      MatchOnce(impl_->code, impl_->jit, text, pos, PCRE2_NO_UTF_CHECK | PCRE2_ANCHORED, data);
  pcre2_match_data_free(data);
  return rc >= 0;
}

}  // namespace viper::models
