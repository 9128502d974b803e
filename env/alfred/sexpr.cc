#include "env/alfred/sexpr.h"

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"

namespace viper::env::alfred {
namespace {

class Parser {
 public:
  explicit Parser(absl::string_view text) : text_(text) {}

  absl::StatusOr<Sexpr> ParseAll() {
    absl::StatusOr<Sexpr> e = Parse(0);
    if (!e.ok()) return e;
    SkipBlanks();
    if (pos_ != text_.size()) return Error("text after the expression");
    return e;
  }

 private:
  // Nesting far beyond any PDDL problem is refused rather than allowed to exhaust the stack.
  static constexpr int kMaxDepth = 200;

  absl::Status Error(absl::string_view what) const {
    return absl::InvalidArgumentError(absl::StrCat("PDDL: ", what, " at byte ", pos_));
  }

  void SkipBlanks() {
    while (pos_ < text_.size()) {
      const char c = text_[pos_];
      if (c == ';') {
        while (pos_ < text_.size() && text_[pos_] != '\n') ++pos_;
      } else if (absl::ascii_isspace(static_cast<unsigned char>(c))) {
        ++pos_;
      } else {
        break;
      }
    }
  }

  absl::StatusOr<Sexpr> Parse(int depth) {
    if (depth > kMaxDepth) return Error("nesting too deep");
    SkipBlanks();
    if (pos_ >= text_.size()) return Error("unexpected end");
    Sexpr out;
    if (text_[pos_] == ')') return Error("unbalanced ')'");
    if (text_[pos_] == '(') {
      ++pos_;
      out.is_list = true;
      while (true) {
        SkipBlanks();
        if (pos_ >= text_.size()) return Error("missing ')'");
        if (text_[pos_] == ')') {
          ++pos_;
          return out;
        }
        absl::StatusOr<Sexpr> item = Parse(depth + 1);
        if (!item.ok()) return item.status();
        out.items.push_back(*std::move(item));
      }
    }
    const size_t start = pos_;
    while (pos_ < text_.size()) {
      const char c = text_[pos_];
      if (c == '(' || c == ')' || c == ';' || absl::ascii_isspace(static_cast<unsigned char>(c)))
        break;
      ++pos_;
    }
    out.atom = absl::AsciiStrToLower(text_.substr(start, pos_ - start));
    return out;
  }

  absl::string_view text_;
  size_t pos_ = 0;
};

}  // namespace

const std::string& Sexpr::Head() const {
  static const std::string kEmpty;
  return is_list && !items.empty() && !items[0].is_list ? items[0].atom : kEmpty;
}

absl::StatusOr<Sexpr> ParseSexpr(absl::string_view text) { return Parser(text).ParseAll(); }

}  // namespace viper::env::alfred
