#include "models/tokenizers/pretokenizer.h"

#include <algorithm>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_replace.h"
#include "common/status_macros.h"
#include "models/tokenizers/tokenizer_regex.h"
#include "models/tokenizers/tokenizer_text.h"

namespace viper::models {

// {"String": "..."} or {"Regex": "..."}, as Split and Replace spell their patterns.
absl::StatusOr<std::unique_ptr<TokenizerRegex>> ParsePattern(const nlohmann::json& j, const JsonLoc& loc) {
  if (j.is_object() && j.contains("String") && j["String"].is_string()) {
    auto re = TokenizerRegex::Literal(j["String"].get<std::string>());
    if (!re.ok()) return JsonError(loc.Field("String"), re.status().message());
    return re;
  }
  if (j.is_object() && j.contains("Regex") && j["Regex"].is_string()) {
    auto re = TokenizerRegex::Compile(j["Regex"].get<std::string>());
    if (!re.ok()) return JsonError(loc.Field("Regex"), re.status().message());
    return re;
  }
  return JsonError(loc, "expected {\"String\": ...} or {\"Regex\": ...}");
}

namespace {

using json = nlohmann::json;


// ---------------------------------------------------------------- normalizers

class SequenceNormalizer : public Normalizer {
 public:
  explicit SequenceNormalizer(std::vector<std::unique_ptr<Normalizer>> steps)
      : steps_(std::move(steps)) {}
  std::string Normalize(std::string text) const override {
    for (const auto& step : steps_) text = step->Normalize(std::move(text));
    return text;
  }

 private:
  std::vector<std::unique_ptr<Normalizer>> steps_;
};

class ReplaceNormalizer : public Normalizer {
 public:
  ReplaceNormalizer(std::unique_ptr<TokenizerRegex> pattern, std::string content)
      : pattern_(std::move(pattern)), content_(std::move(content)) {}
  std::string Normalize(std::string text) const override {
    return pattern_->ReplaceAll(text, content_);
  }

 private:
  std::unique_ptr<TokenizerRegex> pattern_;
  std::string content_;
};

class PrependNormalizer : public Normalizer {
 public:
  explicit PrependNormalizer(std::string prefix) : prefix_(std::move(prefix)) {}
  std::string Normalize(std::string text) const override {
    // HF prepends only to non-empty sections.
    return text.empty() ? text : prefix_ + text;
  }

 private:
  std::string prefix_;
};

class StripNormalizer : public Normalizer {
 public:
  StripNormalizer(bool left, bool right) : left_(left), right_(right) {}
  std::string Normalize(std::string text) const override {
    size_t begin = 0, end = text.size();
    if (left_) {
      while (begin < end) {
        int len;
        if (!IsUnicodeWhitespace(DecodeUtf8At(text, begin, &len))) break;
        begin += len;
      }
    }
    if (right_) {
      while (end > begin) {
        size_t start = end - 1;
        while (start > begin && (static_cast<unsigned char>(text[start]) & 0xC0) == 0x80) --start;
        int len;
        if (!IsUnicodeWhitespace(DecodeUtf8At(text, start, &len))) break;
        end = start;
      }
    }
    return text.substr(begin, end - begin);
  }

 private:
  bool left_, right_;
};

class ByteLevelNormalizer : public Normalizer {
 public:
  std::string Normalize(std::string text) const override { return ByteLevelEncode(text); }
};

// ---------------------------------------------------------------- pre-tokenizers

enum class SplitBehavior { kRemoved, kIsolated, kMergedWithPrevious, kMergedWithNext, kContiguous };

absl::StatusOr<SplitBehavior> ParseBehavior(const json& j, const JsonLoc& loc) {
  VIPER_ASSIGN_OR_RETURN(std::string name, JsonString(j, "behavior", loc));
  if (name == "Removed") return SplitBehavior::kRemoved;
  if (name == "Isolated") return SplitBehavior::kIsolated;
  if (name == "MergedWithPrevious") return SplitBehavior::kMergedWithPrevious;
  if (name == "MergedWithNext") return SplitBehavior::kMergedWithNext;
  if (name == "Contiguous") return SplitBehavior::kContiguous;
  return JsonUnimplemented(loc.Field("behavior"), absl::StrCat("split behavior \"", name, "\""));
}

// A piece of a word: [begin, end) and whether it was a delimiter match.
struct Segment {
  size_t begin, end;
  bool is_match;
};

// Cuts `word` at `matches` the way HF's NormalizedString::split does for `behavior`, appending
// the non-empty pieces to `out`.
void SplitByMatches(absl::string_view word, const std::vector<std::pair<size_t, size_t>>& matches,
                    SplitBehavior behavior, bool invert, std::vector<std::string>* out) {
  std::vector<Segment> segments;
  size_t last = 0;
  for (const auto& [b, e] : matches) {
    if (b > last) segments.push_back({last, b, invert});
    segments.push_back({b, e, !invert});
    last = e;
  }
  if (last < word.size()) segments.push_back({last, word.size(), invert});

  std::vector<std::pair<size_t, size_t>> pieces;
  bool previous_match = false;
  switch (behavior) {
    case SplitBehavior::kRemoved:
      for (const Segment& s : segments) {
        if (!s.is_match) pieces.emplace_back(s.begin, s.end);
      }
      break;
    case SplitBehavior::kIsolated:
      for (const Segment& s : segments) pieces.emplace_back(s.begin, s.end);
      break;
    case SplitBehavior::kMergedWithPrevious:
      for (const Segment& s : segments) {
        if (s.is_match && !previous_match && !pieces.empty()) {
          pieces.back().second = s.end;
        } else {
          pieces.emplace_back(s.begin, s.end);
        }
        previous_match = s.is_match;
      }
      break;
    case SplitBehavior::kMergedWithNext:
      for (auto it = segments.rbegin(); it != segments.rend(); ++it) {
        if (it->is_match && !previous_match && !pieces.empty()) {
          pieces.back().first = it->begin;
        } else {
          pieces.emplace_back(it->begin, it->end);
        }
        previous_match = it->is_match;
      }
      std::reverse(pieces.begin(), pieces.end());
      break;
    case SplitBehavior::kContiguous:
      for (const Segment& s : segments) {
        if (s.is_match && previous_match) {
          pieces.back().second = s.end;
        } else {
          pieces.emplace_back(s.begin, s.end);
        }
        previous_match = s.is_match;
      }
      break;
  }
  for (const auto& [b, e] : pieces) {
    if (e > b) out->emplace_back(word.substr(b, e - b));
  }
}

class SplitPreTokenizer : public PreTokenizer {
 public:
  SplitPreTokenizer(std::unique_ptr<TokenizerRegex> pattern, SplitBehavior behavior, bool invert)
      : pattern_(std::move(pattern)), behavior_(behavior), invert_(invert) {}
  void PreTokenize(const SectionInfo&, std::vector<std::string>* words) const override {
    std::vector<std::string> out;
    for (const std::string& w : *words) {
      SplitByMatches(w, pattern_->FindAll(w), behavior_, invert_, &out);
    }
    *words = std::move(out);
  }

 private:
  std::unique_ptr<TokenizerRegex> pattern_;
  SplitBehavior behavior_;
  bool invert_;
};

class ByteLevelPreTokenizer : public PreTokenizer {
 public:
  ByteLevelPreTokenizer(bool add_prefix_space, std::unique_ptr<TokenizerRegex> regex)
      : add_prefix_space_(add_prefix_space), regex_(std::move(regex)) {}
  void PreTokenize(const SectionInfo&, std::vector<std::string>* words) const override {
    std::vector<std::string> split;
    for (std::string& w : *words) {
      if (add_prefix_space_ && !absl::StartsWith(w, " ")) w.insert(0, " ");
      if (regex_ != nullptr) {
        SplitByMatches(w, regex_->FindAll(w), SplitBehavior::kIsolated, false, &split);
      } else if (!w.empty()) {
        split.push_back(std::move(w));
      }
    }
    for (std::string& w : split) w = ByteLevelEncode(w);
    *words = std::move(split);
  }

 private:
  bool add_prefix_space_;
  std::unique_ptr<TokenizerRegex> regex_;  // null when use_regex is false.
};

// Whitespace keeps the matches of \w+|[^\w\s]+; Digits isolates numbers.
class MatchKeepingPreTokenizer : public PreTokenizer {
 public:
  MatchKeepingPreTokenizer(std::unique_ptr<TokenizerRegex> regex, SplitBehavior behavior,
                           bool invert)
      : regex_(std::move(regex)), behavior_(behavior), invert_(invert) {}
  void PreTokenize(const SectionInfo&, std::vector<std::string>* words) const override {
    std::vector<std::string> out;
    for (const std::string& w : *words) {
      SplitByMatches(w, regex_->FindAll(w), behavior_, invert_, &out);
    }
    *words = std::move(out);
  }

 private:
  std::unique_ptr<TokenizerRegex> regex_;
  SplitBehavior behavior_;
  bool invert_;
};

class WhitespaceSplitPreTokenizer : public PreTokenizer {
 public:
  void PreTokenize(const SectionInfo&, std::vector<std::string>* words) const override {
    std::vector<std::string> out;
    for (const std::string& w : *words) {
      size_t start = 0, pos = 0;
      while (pos < w.size()) {
        int len;
        const char32_t cp = DecodeUtf8At(w, pos, &len);
        if (IsUnicodeWhitespace(cp)) {
          if (pos > start) out.push_back(w.substr(start, pos - start));
          start = pos + len;
        }
        pos += len;
      }
      if (w.size() > start) out.push_back(w.substr(start));
    }
    *words = std::move(out);
  }
};

class MetaspacePreTokenizer : public PreTokenizer {
 public:
  enum class Prepend { kAlways, kFirst, kNever };
  MetaspacePreTokenizer(std::string replacement, Prepend prepend, bool split)
      : replacement_(std::move(replacement)), prepend_(prepend), split_(split) {}
  void PreTokenize(const SectionInfo& section, std::vector<std::string>* words) const override {
    std::vector<std::string> out;
    for (size_t i = 0; i < words->size(); ++i) {
      std::string w = absl::StrReplaceAll((*words)[i], {{" ", replacement_}});
      const bool at_start = section.first && i == 0;
      if (!absl::StartsWith(w, replacement_) &&
          (prepend_ == Prepend::kAlways || (prepend_ == Prepend::kFirst && at_start))) {
        w.insert(0, replacement_);
      }
      if (!split_) {
        if (!w.empty()) out.push_back(std::move(w));
        continue;
      }
      // MergedWithNext on the replacement character: "▁a▁b" -> "▁a", "▁b".
      std::vector<std::pair<size_t, size_t>> matches;
      for (size_t p = w.find(replacement_); p != std::string::npos;
           p = w.find(replacement_, p + replacement_.size())) {
        matches.emplace_back(p, p + replacement_.size());
      }
      SplitByMatches(w, matches, SplitBehavior::kMergedWithNext, false, &out);
    }
    *words = std::move(out);
  }

 private:
  std::string replacement_;
  Prepend prepend_;
  bool split_;
};

class SequencePreTokenizer : public PreTokenizer {
 public:
  explicit SequencePreTokenizer(std::vector<std::unique_ptr<PreTokenizer>> steps)
      : steps_(std::move(steps)) {}
  void PreTokenize(const SectionInfo& section, std::vector<std::string>* words) const override {
    for (const auto& step : steps_) step->PreTokenize(section, words);
  }

 private:
  std::vector<std::unique_ptr<PreTokenizer>> steps_;
};

absl::StatusOr<std::unique_ptr<TokenizerRegex>> CompileBuiltin(absl::string_view pattern,
                                                               const JsonLoc& loc) {
  auto re = TokenizerRegex::Compile(pattern);
  if (!re.ok()) return JsonError(loc, re.status().message());
  return re;
}

}  // namespace

absl::StatusOr<std::unique_ptr<Normalizer>> ParseNormalizer(const json& j, const JsonLoc& loc) {
  if (j.is_null()) return std::unique_ptr<Normalizer>();
  VIPER_ASSIGN_OR_RETURN(std::string type, JsonType(j, loc));
  if (type == "Sequence") {
    const JsonLoc list_loc = loc.Field("normalizers");
    if (!j.contains("normalizers") || !j["normalizers"].is_array()) {
      return JsonError(list_loc, "expected an array");
    }
    std::vector<std::unique_ptr<Normalizer>> steps;
    for (size_t i = 0; i < j["normalizers"].size(); ++i) {
      VIPER_ASSIGN_OR_RETURN(auto step, ParseNormalizer(j["normalizers"][i], list_loc.Index(i)));
      if (step != nullptr) steps.push_back(std::move(step));
    }
    return std::unique_ptr<Normalizer>(new SequenceNormalizer(std::move(steps)));
  }
  if (type == "Replace") {
    if (!j.contains("pattern")) return JsonError(loc.Field("pattern"), "missing");
    VIPER_ASSIGN_OR_RETURN(auto pattern, ParsePattern(j["pattern"], loc.Field("pattern")));
    VIPER_ASSIGN_OR_RETURN(std::string content, JsonString(j, "content", loc));
    return std::unique_ptr<Normalizer>(new ReplaceNormalizer(std::move(pattern), content));
  }
  if (type == "Prepend") {
    VIPER_ASSIGN_OR_RETURN(std::string prepend, JsonString(j, "prepend", loc));
    return std::unique_ptr<Normalizer>(new PrependNormalizer(prepend));
  }
  if (type == "Strip") {
    VIPER_ASSIGN_OR_RETURN(bool left, JsonOptBool(j, "strip_left", loc, true));
    VIPER_ASSIGN_OR_RETURN(bool right, JsonOptBool(j, "strip_right", loc, true));
    return std::unique_ptr<Normalizer>(new StripNormalizer(left, right));
  }
  if (type == "ByteLevel") return std::unique_ptr<Normalizer>(new ByteLevelNormalizer());
  // NFC/NFKC/Lowercase/... need Unicode tables this build does not carry.
  return JsonUnimplemented(loc.Field("type"), absl::StrCat("normalizer \"", type, "\""));
}

absl::StatusOr<std::unique_ptr<PreTokenizer>> ParsePreTokenizer(const json& j, const JsonLoc& loc) {
  if (j.is_null()) return std::unique_ptr<PreTokenizer>();
  VIPER_ASSIGN_OR_RETURN(std::string type, JsonType(j, loc));
  if (type == "Sequence") {
    const JsonLoc list_loc = loc.Field("pretokenizers");
    if (!j.contains("pretokenizers") || !j["pretokenizers"].is_array()) {
      return JsonError(list_loc, "expected an array");
    }
    std::vector<std::unique_ptr<PreTokenizer>> steps;
    for (size_t i = 0; i < j["pretokenizers"].size(); ++i) {
      VIPER_ASSIGN_OR_RETURN(auto step,
                             ParsePreTokenizer(j["pretokenizers"][i], list_loc.Index(i)));
      if (step != nullptr) steps.push_back(std::move(step));
    }
    return std::unique_ptr<PreTokenizer>(new SequencePreTokenizer(std::move(steps)));
  }
  if (type == "ByteLevel") {
    VIPER_ASSIGN_OR_RETURN(bool add_prefix_space, JsonOptBool(j, "add_prefix_space", loc, true));
    VIPER_ASSIGN_OR_RETURN(bool use_regex, JsonOptBool(j, "use_regex", loc, true));
    std::unique_ptr<TokenizerRegex> regex;
    if (use_regex) {
      VIPER_ASSIGN_OR_RETURN(regex, CompileBuiltin(kGpt2SplitPattern, loc));
    }
    return std::unique_ptr<PreTokenizer>(
        new ByteLevelPreTokenizer(add_prefix_space, std::move(regex)));
  }
  if (type == "Split") {
    if (!j.contains("pattern")) return JsonError(loc.Field("pattern"), "missing");
    VIPER_ASSIGN_OR_RETURN(auto pattern, ParsePattern(j["pattern"], loc.Field("pattern")));
    VIPER_ASSIGN_OR_RETURN(SplitBehavior behavior, ParseBehavior(j, loc));
    VIPER_ASSIGN_OR_RETURN(bool invert, JsonOptBool(j, "invert", loc, false));
    return std::unique_ptr<PreTokenizer>(
        new SplitPreTokenizer(std::move(pattern), behavior, invert));
  }
  if (type == "Whitespace") {
    VIPER_ASSIGN_OR_RETURN(auto regex, CompileBuiltin(R"(\w+|[^\w\s]+)", loc));
    return std::unique_ptr<PreTokenizer>(
        new MatchKeepingPreTokenizer(std::move(regex), SplitBehavior::kRemoved, true));
  }
  if (type == "WhitespaceSplit") {
    return std::unique_ptr<PreTokenizer>(new WhitespaceSplitPreTokenizer());
  }
  if (type == "Digits") {
    VIPER_ASSIGN_OR_RETURN(bool individual, JsonOptBool(j, "individual_digits", loc, false));
    VIPER_ASSIGN_OR_RETURN(auto regex, CompileBuiltin(R"(\p{N})", loc));
    return std::unique_ptr<PreTokenizer>(new MatchKeepingPreTokenizer(
        std::move(regex), individual ? SplitBehavior::kIsolated : SplitBehavior::kContiguous,
        false));
  }
  if (type == "Metaspace") {
    VIPER_ASSIGN_OR_RETURN(std::string replacement,
                           JsonOptString(j, "replacement", loc, "\xE2\x96\x81"));
    VIPER_ASSIGN_OR_RETURN(bool split, JsonOptBool(j, "split", loc, true));
    // Older files say add_prefix_space; newer ones prepend_scheme.
    VIPER_ASSIGN_OR_RETURN(bool add_prefix_space, JsonOptBool(j, "add_prefix_space", loc, true));
    VIPER_ASSIGN_OR_RETURN(
        std::string scheme,
        JsonOptString(j, "prepend_scheme", loc, add_prefix_space ? "always" : "never"));
    MetaspacePreTokenizer::Prepend prepend;
    if (scheme == "always") {
      prepend = MetaspacePreTokenizer::Prepend::kAlways;
    } else if (scheme == "first") {
      prepend = MetaspacePreTokenizer::Prepend::kFirst;
    } else if (scheme == "never") {
      prepend = MetaspacePreTokenizer::Prepend::kNever;
    } else {
      return JsonUnimplemented(loc.Field("prepend_scheme"), absl::StrCat("\"", scheme, "\""));
    }
    return std::unique_ptr<PreTokenizer>(new MetaspacePreTokenizer(replacement, prepend, split));
  }
  return JsonUnimplemented(loc.Field("type"), absl::StrCat("pre_tokenizer \"", type, "\""));
}

}  // namespace viper::models
