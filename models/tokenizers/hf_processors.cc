#include "models/tokenizers/hf_processors.h"

#include <cctype>
#include <string>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_replace.h"
#include "common/status_macros.h"
#include "models/tokenizers/pretokenizer.h"
#include "models/tokenizers/tokenizer_regex.h"
#include "models/tokenizers/tokenizer_text.h"

namespace viper::models {
namespace {

using json = nlohmann::json;

// ---------------------------------------------------------------- post-processors

// Prefix and suffix ids around the sequence; what every supported template reduces to for a
// single input.
class WrapProcessor : public PostProcessor {
 public:
  WrapProcessor(std::vector<int32_t> prefix, std::vector<int32_t> suffix)
      : prefix_(std::move(prefix)), suffix_(std::move(suffix)) {}
  void Process(std::vector<int32_t>* ids) const override {
    ids->insert(ids->begin(), prefix_.begin(), prefix_.end());
    ids->insert(ids->end(), suffix_.begin(), suffix_.end());
  }
  int32_t LeadingId() const override { return prefix_.empty() ? -1 : prefix_.front(); }
  int32_t TrailingId() const override { return suffix_.empty() ? -1 : suffix_.back(); }

 private:
  std::vector<int32_t> prefix_, suffix_;
};

class SequenceProcessor : public PostProcessor {
 public:
  explicit SequenceProcessor(std::vector<std::unique_ptr<PostProcessor>> steps)
      : steps_(std::move(steps)) {}
  void Process(std::vector<int32_t>* ids) const override {
    for (const auto& step : steps_) step->Process(ids);
  }
  int32_t LeadingId() const override {
    int32_t id = -1;
    for (const auto& step : steps_) id = step->LeadingId() >= 0 ? step->LeadingId() : id;
    return id;
  }
  int32_t TrailingId() const override {
    int32_t id = -1;
    for (const auto& step : steps_) id = step->TrailingId() >= 0 ? step->TrailingId() : id;
    return id;
  }

 private:
  std::vector<std::unique_ptr<PostProcessor>> steps_;
};

absl::StatusOr<std::unique_ptr<PostProcessor>> ParseTemplate(const json& j, const JsonLoc& loc) {
  const JsonLoc single_loc = loc.Field("single");
  if (!j.contains("single") || !j["single"].is_array()) {
    return JsonError(single_loc, "expected an array of template pieces");
  }
  const JsonLoc specials_loc = loc.Field("special_tokens");
  const json specials = j.value("special_tokens", json::object());
  if (!specials.is_object()) return JsonError(specials_loc, "expected an object");
  std::vector<int32_t> prefix, suffix;
  bool seen_sequence = false;
  for (size_t i = 0; i < j["single"].size(); ++i) {
    const json& piece = j["single"][i];
    const JsonLoc piece_loc = single_loc.Index(i);
    if (piece.contains("Sequence")) {
      VIPER_ASSIGN_OR_RETURN(std::string id,
                             JsonString(piece["Sequence"], "id", piece_loc.Field("Sequence")));
      if (id != "A" || seen_sequence) {
        return JsonError(piece_loc, absl::StrCat("single template must use $A once, got $", id));
      }
      seen_sequence = true;
      continue;
    }
    if (!piece.contains("SpecialToken")) {
      return JsonError(piece_loc, "expected {\"Sequence\": ...} or {\"SpecialToken\": ...}");
    }
    VIPER_ASSIGN_OR_RETURN(
        std::string name, JsonString(piece["SpecialToken"], "id", piece_loc.Field("SpecialToken")));
    const JsonLoc token_loc = specials_loc.Field(name);
    if (!specials.contains(name)) return JsonError(token_loc, "not defined");
    const json& token = specials[name];
    if (!token.contains("ids") || !token["ids"].is_array()) {
      return JsonError(token_loc.Field("ids"), "expected an array of ids");
    }
    for (size_t k = 0; k < token["ids"].size(); ++k) {
      if (!token["ids"][k].is_number_integer()) {
        return JsonError(token_loc.Field("ids").Index(k), "expected an integer id");
      }
      (seen_sequence ? suffix : prefix).push_back(token["ids"][k].get<int32_t>());
    }
  }
  if (!seen_sequence) return JsonError(single_loc, "template never places $A");
  return std::unique_ptr<PostProcessor>(new WrapProcessor(prefix, suffix));
}

// RobertaProcessing / BertProcessing: "cls": [token, id], "sep": [token, id].
absl::StatusOr<int32_t> ParseTokenPairId(const json& j, absl::string_view key, const JsonLoc& loc) {
  const std::string k(key);
  if (!j.contains(k) || !j[k].is_array() || j[k].size() != 2 || !j[k][1].is_number_integer()) {
    return JsonError(loc.Field(key), "expected [token, id]");
  }
  return j[k][1].get<int32_t>();
}

// ---------------------------------------------------------------- decoders

class ByteLevelDecoder : public Decoder {
 public:
  std::vector<std::string> DecodeChain(std::vector<std::string> tokens) const override {
    std::string bytes;
    for (const std::string& token : tokens) {
      std::string mapped;
      bool ok = true;
      size_t pos = 0;
      while (pos < token.size() && ok) {
        int len;
        const int b = UnicodeToByte(DecodeUtf8At(token, pos, &len));
        ok = b >= 0;
        mapped.push_back(static_cast<char>(b));
        pos += len;
      }
      // A token outside the byte alphabet (an added token, say) stands for itself.
      bytes += ok ? mapped : token;
    }
    return {SanitizeUtf8(bytes)};
  }
};

class ReplaceDecoder : public Decoder {
 public:
  ReplaceDecoder(std::unique_ptr<TokenizerRegex> pattern, std::string content)
      : pattern_(std::move(pattern)), content_(std::move(content)) {}
  std::vector<std::string> DecodeChain(std::vector<std::string> tokens) const override {
    for (std::string& t : tokens) t = pattern_->ReplaceAll(t, content_);
    return tokens;
  }

 private:
  std::unique_ptr<TokenizerRegex> pattern_;
  std::string content_;
};

class ByteFallbackDecoder : public Decoder {
 public:
  std::vector<std::string> DecodeChain(std::vector<std::string> tokens) const override {
    std::vector<std::string> out;
    std::string pending;  // Bytes of consecutive <0xNN> tokens.
    size_t pending_count = 0;
    const auto flush = [&] {
      if (pending_count == 0) return;
      if (SanitizeUtf8(pending) == pending) {
        out.push_back(pending);
      } else {
        // HF emits one U+FFFD per byte token when the bytes are not UTF-8.
        for (size_t i = 0; i < pending_count; ++i) out.push_back("\xEF\xBF\xBD");
      }
      pending.clear();
      pending_count = 0;
    };
    for (std::string& t : tokens) {
      int byte = -1;
      if (t.size() == 6 && t.compare(0, 3, "<0x") == 0 && t[5] == '>' &&
          std::isxdigit(static_cast<unsigned char>(t[3])) &&
          std::isxdigit(static_cast<unsigned char>(t[4]))) {
        byte = std::stoi(t.substr(3, 2), nullptr, 16);
      }
      if (byte >= 0) {
        pending.push_back(static_cast<char>(byte));
        ++pending_count;
      } else {
        flush();
        out.push_back(std::move(t));
      }
    }
    flush();
    return out;
  }
};

class FuseDecoder : public Decoder {
 public:
  std::vector<std::string> DecodeChain(std::vector<std::string> tokens) const override {
    return {absl::StrJoin(tokens, "")};
  }
};

class StripDecoder : public Decoder {
 public:
  StripDecoder(std::string content, int64_t start, int64_t stop)
      : content_(std::move(content)), start_(start), stop_(stop) {}
  std::vector<std::string> DecodeChain(std::vector<std::string> tokens) const override {
    for (std::string& t : tokens) {
      size_t begin = 0, end = t.size();
      for (int64_t i = 0; i < start_ && t.compare(begin, content_.size(), content_) == 0 &&
                          begin + content_.size() <= end;
           ++i) {
        begin += content_.size();
      }
      for (int64_t i = 0; i < stop_ && end >= begin + content_.size() &&
                          t.compare(end - content_.size(), content_.size(), content_) == 0;
           ++i) {
        end -= content_.size();
      }
      t = t.substr(begin, end - begin);
    }
    return tokens;
  }

 private:
  std::string content_;
  int64_t start_, stop_;
};

class MetaspaceDecoder : public Decoder {
 public:
  MetaspaceDecoder(std::string replacement, bool strip_first)
      : replacement_(std::move(replacement)), strip_first_(strip_first) {}
  std::vector<std::string> DecodeChain(std::vector<std::string> tokens) const override {
    for (size_t i = 0; i < tokens.size(); ++i) {
      // As HF: in the first token the replacement vanishes, elsewhere it is a space.
      tokens[i] =
          absl::StrReplaceAll(tokens[i], {{replacement_, i == 0 && strip_first_ ? "" : " "}});
    }
    return tokens;
  }

 private:
  std::string replacement_;
  bool strip_first_;
};

class BpeSuffixDecoder : public Decoder {
 public:
  explicit BpeSuffixDecoder(std::string suffix) : suffix_(std::move(suffix)) {}
  std::vector<std::string> DecodeChain(std::vector<std::string> tokens) const override {
    for (size_t i = 0; i < tokens.size(); ++i) {
      tokens[i] = absl::StrReplaceAll(tokens[i], {{suffix_, i + 1 == tokens.size() ? "" : " "}});
    }
    return tokens;
  }

 private:
  std::string suffix_;
};

class SequenceDecoder : public Decoder {
 public:
  explicit SequenceDecoder(std::vector<std::unique_ptr<Decoder>> steps)
      : steps_(std::move(steps)) {}
  std::vector<std::string> DecodeChain(std::vector<std::string> tokens) const override {
    for (const auto& step : steps_) tokens = step->DecodeChain(std::move(tokens));
    return tokens;
  }

 private:
  std::vector<std::unique_ptr<Decoder>> steps_;
};


}  // namespace

absl::StatusOr<std::unique_ptr<PostProcessor>> ParsePostProcessor(const json& j,
                                                                  const JsonLoc& loc) {
  if (j.is_null()) return std::unique_ptr<PostProcessor>();
  VIPER_ASSIGN_OR_RETURN(std::string type, JsonType(j, loc));
  if (type == "TemplateProcessing") return ParseTemplate(j, loc);
  if (type == "RobertaProcessing" || type == "BertProcessing") {
    VIPER_ASSIGN_OR_RETURN(int32_t cls, ParseTokenPairId(j, "cls", loc));
    VIPER_ASSIGN_OR_RETURN(int32_t sep, ParseTokenPairId(j, "sep", loc));
    return std::unique_ptr<PostProcessor>(new WrapProcessor({cls}, {sep}));
  }
  if (type == "ByteLevel") {
    // Only adjusts offsets, which this library does not report.
    return std::unique_ptr<PostProcessor>(new WrapProcessor({}, {}));
  }
  if (type == "Sequence") {
    const JsonLoc list_loc = loc.Field("processors");
    if (!j.contains("processors") || !j["processors"].is_array()) {
      return JsonError(list_loc, "expected an array");
    }
    std::vector<std::unique_ptr<PostProcessor>> steps;
    for (size_t i = 0; i < j["processors"].size(); ++i) {
      VIPER_ASSIGN_OR_RETURN(auto step, ParsePostProcessor(j["processors"][i], list_loc.Index(i)));
      if (step != nullptr) steps.push_back(std::move(step));
    }
    return std::unique_ptr<PostProcessor>(new SequenceProcessor(std::move(steps)));
  }
  return JsonUnimplemented(loc.Field("type"), absl::StrCat("post_processor \"", type, "\""));
}

absl::StatusOr<std::unique_ptr<Decoder>> ParseDecoder(const json& j, const JsonLoc& loc) {
  if (j.is_null()) return std::unique_ptr<Decoder>();
  VIPER_ASSIGN_OR_RETURN(std::string type, JsonType(j, loc));
  if (type == "ByteLevel") return std::unique_ptr<Decoder>(new ByteLevelDecoder());
  if (type == "ByteFallback") return std::unique_ptr<Decoder>(new ByteFallbackDecoder());
  if (type == "Fuse") return std::unique_ptr<Decoder>(new FuseDecoder());
  if (type == "Replace") {
    if (!j.contains("pattern")) return JsonError(loc.Field("pattern"), "missing");
    VIPER_ASSIGN_OR_RETURN(auto pattern, ParsePattern(j["pattern"], loc.Field("pattern")));
    VIPER_ASSIGN_OR_RETURN(std::string content, JsonString(j, "content", loc));
    return std::unique_ptr<Decoder>(new ReplaceDecoder(std::move(pattern), content));
  }
  if (type == "Strip") {
    VIPER_ASSIGN_OR_RETURN(std::string content, JsonString(j, "content", loc));
    VIPER_ASSIGN_OR_RETURN(int64_t start, JsonOptInt(j, "start", loc, 0));
    VIPER_ASSIGN_OR_RETURN(int64_t stop, JsonOptInt(j, "stop", loc, 0));
    return std::unique_ptr<Decoder>(new StripDecoder(content, start, stop));
  }
  if (type == "Metaspace") {
    VIPER_ASSIGN_OR_RETURN(std::string replacement,
                           JsonOptString(j, "replacement", loc, "\xE2\x96\x81"));
    VIPER_ASSIGN_OR_RETURN(bool add_prefix_space, JsonOptBool(j, "add_prefix_space", loc, true));
    VIPER_ASSIGN_OR_RETURN(
        std::string scheme,
        JsonOptString(j, "prepend_scheme", loc, add_prefix_space ? "always" : "never"));
    return std::unique_ptr<Decoder>(new MetaspaceDecoder(replacement, scheme != "never"));
  }
  if (type == "BPEDecoder") {
    VIPER_ASSIGN_OR_RETURN(std::string suffix, JsonOptString(j, "suffix", loc, "</w>"));
    return std::unique_ptr<Decoder>(new BpeSuffixDecoder(suffix));
  }
  if (type == "Sequence") {
    const JsonLoc list_loc = loc.Field("decoders");
    if (!j.contains("decoders") || !j["decoders"].is_array()) {
      return JsonError(list_loc, "expected an array");
    }
    std::vector<std::unique_ptr<Decoder>> steps;
    for (size_t i = 0; i < j["decoders"].size(); ++i) {
      VIPER_ASSIGN_OR_RETURN(auto step, ParseDecoder(j["decoders"][i], list_loc.Index(i)));
      if (step != nullptr) steps.push_back(std::move(step));
    }
    return std::unique_ptr<Decoder>(new SequenceDecoder(std::move(steps)));
  }
  return JsonUnimplemented(loc.Field("type"), absl::StrCat("decoder \"", type, "\""));
}

}  // namespace viper::models
