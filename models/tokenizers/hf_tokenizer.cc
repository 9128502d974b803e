#include "models/tokenizers/hf_tokenizer.h"

#include <algorithm>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/status_macros.h"
#include "models/tokenizers/tokenizer_regex.h"
#include "models/tokenizers/tokenizer_text.h"

namespace viper::models {
namespace {

using json = nlohmann::json;

absl::StatusOr<std::string> ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat(path, ": cannot open"));
  std::ostringstream buffer;
  buffer << in.rdbuf();
  if (in.bad()) return absl::DataLossError(absl::StrCat(path, ": read failed"));
  return buffer.str();
}

absl::StatusOr<json> ParseJsonText(absl::string_view text, const std::string& file) {
  // nlohmann reports malformed input by exception; keep it inside this boundary.
  try {
    return json::parse(text.begin(), text.end());
  } catch (const json::parse_error& e) {
    return absl::InvalidArgumentError(absl::StrCat(file, ": not valid JSON: ", e.what()));
  }
}

// "bos_token": "<s>" or {"content": "<s>", ...}; empty when absent or null.
absl::StatusOr<std::string> ConfigTokenName(const json& config, absl::string_view key,
                                            const std::string& file) {
  const std::string k(key);
  if (!config.contains(k) || config[k].is_null()) return std::string();
  const json& v = config[k];
  if (v.is_string()) return v.get<std::string>();
  if (v.is_object() && v.contains("content") && v["content"].is_string()) {
    return v["content"].get<std::string>();
  }
  return JsonError({file, k}, "expected a token string or {\"content\": ...}");
}

// Fills the empty fields of `names` from a tokenizer_config.json-like file, if it exists.
absl::Status MergeConfigNames(const std::filesystem::path& file, SpecialTokenNames* names) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(file, ec)) return absl::OkStatus();
  VIPER_ASSIGN_OR_RETURN(std::string text, ReadFile(file.string()));
  VIPER_ASSIGN_OR_RETURN(json config, ParseJsonText(text, file.string()));
  if (!config.is_object()) return JsonError({file.string(), ""}, "expected an object");
  for (auto [key, field] :
       {std::pair{"bos_token", &names->bos}, std::pair{"eos_token", &names->eos},
        std::pair{"pad_token", &names->pad}}) {
    if (!field->empty()) continue;
    VIPER_ASSIGN_OR_RETURN(*field, ConfigTokenName(config, key, file.string()));
  }
  return absl::OkStatus();
}

bool IsWordChar(absl::string_view text, size_t pos) {
  static const TokenizerRegex* const kWord =
      TokenizerRegex::Compile(R"([\p{L}\p{N}])").value().release();
  return kWord->MatchesAt(text, pos);
}

// Start of the code point that ends right before `pos`.
size_t PrevCharStart(absl::string_view text, size_t pos) {
  size_t p = pos - 1;
  while (p > 0 && (static_cast<unsigned char>(text[p]) & 0xC0) == 0x80) --p;
  return p;
}

}  // namespace

void HfTokenizer::AddedMatcher::Add(std::string pattern, const AddedToken* token) {
  if (pattern.empty()) return;
  by_first_byte_[static_cast<unsigned char>(pattern[0])].emplace_back(std::move(pattern), token);
}

void HfTokenizer::AddedMatcher::Finish() {
  for (auto& [byte, list] : by_first_byte_) {
    std::stable_sort(list.begin(), list.end(),
                     [](const auto& a, const auto& b) { return a.first.size() > b.first.size(); });
  }
}

const HfTokenizer::AddedToken* HfTokenizer::AddedMatcher::LongestAt(absl::string_view text,
                                                                    size_t pos, size_t* len) const {
  auto it = by_first_byte_.find(static_cast<unsigned char>(text[pos]));
  if (it == by_first_byte_.end()) return nullptr;
  for (const auto& [pattern, token] : it->second) {
    if (text.substr(pos, pattern.size()) == pattern) {
      *len = pattern.size();
      return token;
    }
  }
  return nullptr;
}

absl::StatusOr<std::unique_ptr<HfTokenizer>> HfTokenizer::FromFile(const std::string& path) {
  VIPER_ASSIGN_OR_RETURN(std::string text, ReadFile(path));
  SpecialTokenNames names;
  const std::filesystem::path dir = std::filesystem::path(path).parent_path();
  VIPER_RETURN_IF_ERROR(MergeConfigNames(dir / "tokenizer_config.json", &names));
  VIPER_RETURN_IF_ERROR(MergeConfigNames(dir / "special_tokens_map.json", &names));
  return FromJson(text, path, names);
}

absl::StatusOr<std::unique_ptr<HfTokenizer>> HfTokenizer::FromJson(absl::string_view json_text,
                                                                   const std::string& file,
                                                                   const SpecialTokenNames& names) {
  VIPER_ASSIGN_OR_RETURN(json root, ParseJsonText(json_text, file));
  const JsonLoc loc{file, ""};
  if (!root.is_object()) return JsonError(loc, "expected a tokenizer.json object");
  auto tok = std::unique_ptr<HfTokenizer>(new HfTokenizer());
  if (!root.contains("model")) return JsonError(loc.Field("model"), "missing");
  VIPER_ASSIGN_OR_RETURN(tok->model_, ParseTokenModel(root["model"], loc.Field("model")));
  const auto field = [&](const char* key) { return root.value(key, json()); };
  VIPER_ASSIGN_OR_RETURN(tok->normalizer_,
                         ParseNormalizer(field("normalizer"), loc.Field("normalizer")));
  VIPER_ASSIGN_OR_RETURN(tok->pre_tokenizer_,
                         ParsePreTokenizer(field("pre_tokenizer"), loc.Field("pre_tokenizer")));
  VIPER_ASSIGN_OR_RETURN(tok->post_processor_,
                         ParsePostProcessor(field("post_processor"), loc.Field("post_processor")));
  VIPER_ASSIGN_OR_RETURN(tok->decoder_, ParseDecoder(field("decoder"), loc.Field("decoder")));
  VIPER_RETURN_IF_ERROR(tok->ParseAddedTokens(field("added_tokens"), loc.Field("added_tokens")));
  VIPER_RETURN_IF_ERROR(tok->ResolveSpecialIds(names, file));
  return tok;
}

absl::Status HfTokenizer::ParseAddedTokens(const json& j, const JsonLoc& loc) {
  if (j.is_null()) return absl::OkStatus();
  if (!j.is_array()) return JsonError(loc, "expected an array");
  for (size_t i = 0; i < j.size(); ++i) {
    const JsonLoc at = loc.Index(i);
    const json& t = j[i];
    if (!t.is_object()) return JsonError(at, "expected an object");
    auto token = std::make_unique<AddedToken>();
    VIPER_ASSIGN_OR_RETURN(int64_t id, JsonOptInt(t, "id", at, -1));
    if (id < 0 || id > INT32_MAX) return JsonError(at.Field("id"), "expected a non-negative id");
    token->id = static_cast<int32_t>(id);
    VIPER_ASSIGN_OR_RETURN(token->content, JsonString(t, "content", at));
    if (token->content.empty()) return JsonError(at.Field("content"), "empty token");
    VIPER_ASSIGN_OR_RETURN(token->special, JsonOptBool(t, "special", at, false));
    VIPER_ASSIGN_OR_RETURN(token->single_word, JsonOptBool(t, "single_word", at, false));
    VIPER_ASSIGN_OR_RETURN(token->lstrip, JsonOptBool(t, "lstrip", at, false));
    VIPER_ASSIGN_OR_RETURN(token->rstrip, JsonOptBool(t, "rstrip", at, false));
    VIPER_ASSIGN_OR_RETURN(token->normalized, JsonOptBool(t, "normalized", at, !token->special));
    const AddedToken* ptr = token.get();
    added_by_id_[ptr->id] = ptr;
    added_by_content_[ptr->content] = ptr;
    if (ptr->normalized && normalizer_ != nullptr) {
      normalized_matcher_.Add(normalizer_->Normalize(ptr->content), ptr);
    } else if (ptr->normalized) {
      normalized_matcher_.Add(ptr->content, ptr);
    } else {
      raw_matcher_.Add(ptr->content, ptr);
    }
    added_.push_back(std::move(token));
  }
  raw_matcher_.Finish();
  normalized_matcher_.Finish();
  return absl::OkStatus();
}

absl::Status HfTokenizer::ResolveSpecialIds(const SpecialTokenNames& names,
                                            const std::string& file) {
  const auto resolve = [&](const std::string& name, const char* field,
                           int32_t* id) -> absl::Status {
    if (name.empty()) return absl::OkStatus();
    *id = TokenToId(name);
    if (*id < 0) {
      return JsonError({file, field},
                       absl::StrCat("\"", name, "\" (from tokenizer_config.json) is not a token"));
    }
    return absl::OkStatus();
  };
  VIPER_RETURN_IF_ERROR(resolve(names.bos, "bos_token", &bos_id_));
  VIPER_RETURN_IF_ERROR(resolve(names.eos, "eos_token", &eos_id_));
  VIPER_RETURN_IF_ERROR(resolve(names.pad, "pad_token", &pad_id_));
  // No config: the post-processor's first / last special token, then well-known names.
  const auto first_known = [&](std::initializer_list<const char*> candidates) {
    for (const char* c : candidates) {
      const int32_t id = TokenToId(c);
      if (id >= 0) return id;
    }
    return -1;
  };
  if (names.bos.empty()) {
    bos_id_ = post_processor_ != nullptr ? post_processor_->LeadingId() : -1;
    if (bos_id_ < 0) bos_id_ = first_known({"<s>", "<|begin_of_text|>", "<bos>", "[CLS]"});
  }
  if (names.eos.empty()) {
    eos_id_ = post_processor_ != nullptr ? post_processor_->TrailingId() : -1;
    if (eos_id_ < 0) {
      eos_id_ = first_known({"</s>", "<|end_of_text|>", "<|endoftext|>", "<eos>", "[SEP]"});
    }
  }
  if (names.pad.empty()) pad_id_ = first_known({"<pad>", "<|pad|>", "[PAD]"});
  return absl::OkStatus();
}

std::vector<HfTokenizer::Piece> HfTokenizer::SplitOnAdded(const std::string& text,
                                                          const AddedMatcher& matcher,
                                                          bool at_start) const {
  std::vector<Piece> pieces;
  if (matcher.empty()) {
    pieces.push_back({nullptr, text, at_start});
    return pieces;
  }
  size_t start_offset = 0, pos = 0;
  while (pos < text.size()) {
    size_t len = 0;
    const AddedToken* token = matcher.LongestAt(text, pos, &len);
    if (token == nullptr) {
      ++pos;
      continue;
    }
    size_t start = pos, stop = pos + len;
    pos = stop;
    if (token->single_word) {
      const bool space_before = start == 0 || !IsWordChar(text, PrevCharStart(text, start));
      const bool space_after = stop == text.size() || !IsWordChar(text, stop);
      if (!space_before || !space_after) continue;
    }
    if (token->lstrip) {
      size_t s = start;
      while (s > start_offset) {
        const size_t p = PrevCharStart(text, s);
        int l;
        if (!IsUnicodeWhitespace(DecodeUtf8At(text, p, &l))) break;
        s = p;
      }
      start = s;
    }
    if (token->rstrip) {
      while (stop < text.size()) {
        int l;
        if (!IsUnicodeWhitespace(DecodeUtf8At(text, stop, &l))) break;
        stop += l;
      }
      pos = stop;
    }
    if (start > start_offset) {
      pieces.push_back({nullptr, text.substr(start_offset, start - start_offset),
                        at_start && start_offset == 0});
    }
    pieces.push_back({token, "", at_start && start == 0});
    start_offset = stop;
  }
  if (start_offset < text.size()) {
    pieces.push_back({nullptr, text.substr(start_offset), at_start && start_offset == 0});
  }
  return pieces;
}

void HfTokenizer::EncodeSection(const std::string& text, bool at_start,
                                std::vector<int32_t>* ids) const {
  std::vector<std::string> words = {text};
  if (pre_tokenizer_ != nullptr) pre_tokenizer_->PreTokenize(SectionInfo{at_start}, &words);
  for (const std::string& w : words) model_->Tokenize(w, ids);
}

std::vector<int32_t> HfTokenizer::Encode(absl::string_view input, bool add_special_tokens) const {
  const std::string text = SanitizeUtf8(input);
  std::vector<int32_t> ids;
  for (Piece& raw : SplitOnAdded(text, raw_matcher_, true)) {
    if (raw.token != nullptr) {
      ids.push_back(raw.token->id);
      continue;
    }
    std::string normalized =
        normalizer_ != nullptr ? normalizer_->Normalize(std::move(raw.text)) : std::move(raw.text);
    if (normalized.empty()) continue;
    for (Piece& piece : SplitOnAdded(normalized, normalized_matcher_, raw.at_start)) {
      if (piece.token != nullptr) {
        ids.push_back(piece.token->id);
      } else {
        EncodeSection(piece.text, piece.at_start, &ids);
      }
    }
  }
  if (add_special_tokens && post_processor_ != nullptr) post_processor_->Process(&ids);
  return ids;
}

std::string HfTokenizer::Decode(const std::vector<int32_t>& ids, bool skip_special_tokens) const {
  std::vector<std::string> tokens;
  tokens.reserve(ids.size());
  for (int32_t id : ids) {
    auto added = added_by_id_.find(id);
    if (added != added_by_id_.end()) {
      if (!(skip_special_tokens && added->second->special)) {
        tokens.push_back(added->second->content);
      }
      continue;
    }
    std::optional<std::string> token = model_->IdToToken(id);
    if (token.has_value()) tokens.push_back(std::move(*token));
  }
  // Without a decoder HF joins the tokens with spaces (WordLevel files rely on it).
  if (decoder_ == nullptr) return SanitizeUtf8(absl::StrJoin(tokens, " "));
  return SanitizeUtf8(absl::StrJoin(decoder_->DecodeChain(std::move(tokens)), ""));
}

std::string HfTokenizer::IdToToken(int32_t id) const {
  auto added = added_by_id_.find(id);
  if (added != added_by_id_.end()) return added->second->content;
  return model_->IdToToken(id).value_or("");
}

int32_t HfTokenizer::TokenToId(absl::string_view token) const {
  auto added = added_by_content_.find(token);
  if (added != added_by_content_.end()) return added->second->id;
  return model_->TokenToId(token);
}

int32_t HfTokenizer::vocab_size() const {
  int32_t size = model_->vocab_size();
  for (const auto& t : added_) size = std::max(size, t->id + 1);
  return size;
}

bool HfTokenizer::IsSpecial(int32_t id) const {
  auto added = added_by_id_.find(id);
  return added != added_by_id_.end() && added->second->special;
}

}  // namespace viper::models
