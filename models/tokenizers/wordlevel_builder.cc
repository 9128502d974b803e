#include "models/tokenizers/wordlevel_builder.h"

#include <filesystem>
#include <fstream>

#include "absl/container/flat_hash_set.h"
#include "absl/strings/str_cat.h"
#include "models/tokenizers/tokenizer_text.h"
#include "nlohmann/json.hpp"

namespace viper::models {
namespace {

using ojson = nlohmann::ordered_json;

bool HasWhitespace(const std::string& s) {
  size_t pos = 0;
  while (pos < s.size()) {
    int len;
    if (IsUnicodeWhitespace(DecodeUtf8At(s, pos, &len))) return true;
    pos += len;
  }
  return false;
}

absl::Status CheckToken(const std::string& token, absl::string_view what) {
  if (token.empty()) return absl::InvalidArgumentError(absl::StrCat(what, " is empty"));
  if (SanitizeUtf8(token) != token) {
    return absl::InvalidArgumentError(absl::StrCat(what, " \"", token, "\" is not UTF-8"));
  }
  if (HasWhitespace(token)) {
    // WhitespaceSplit would never produce it, so it could not be encoded.
    return absl::InvalidArgumentError(absl::StrCat(what, " \"", token, "\" contains whitespace"));
  }
  return absl::OkStatus();
}

// The field set HF tokenizers writes for an AddedToken.
ojson AddedTokenJson(int id, const std::string& content) {
  return ojson{{"id", id},        {"content", content},  {"single_word", false}, {"lstrip", false},
               {"rstrip", false}, {"normalized", false}, {"special", true}};
}

}  // namespace

absl::StatusOr<std::string> BuildWordLevelTokenizerJson(const std::vector<std::string>& words,
                                                        const WordLevelSpecialTokens& specials) {
  const std::vector<std::string> special_list = {specials.pad, specials.bos, specials.eos,
                                                 specials.unk};
  absl::flat_hash_set<std::string> seen;
  ojson vocab = ojson::object();
  ojson added = ojson::array();
  for (size_t i = 0; i < special_list.size(); ++i) {
    if (auto s = CheckToken(special_list[i], "special token"); !s.ok()) return s;
    if (!seen.insert(special_list[i]).second) {
      return absl::InvalidArgumentError(
          absl::StrCat("special token \"", special_list[i], "\" is listed twice"));
    }
    vocab[special_list[i]] = static_cast<int>(i);
    added.push_back(AddedTokenJson(static_cast<int>(i), special_list[i]));
  }
  const absl::flat_hash_set<std::string> special_set(special_list.begin(), special_list.end());
  int next_id = static_cast<int>(special_list.size());
  for (size_t i = 0; i < words.size(); ++i) {
    const std::string& w = words[i];
    if (auto s = CheckToken(w, absl::StrCat("word ", i)); !s.ok()) return s;
    if (special_set.contains(w)) {
      return absl::InvalidArgumentError(
          absl::StrCat("word ", i, " \"", w, "\" is also a special token"));
    }
    if (!seen.insert(w).second) continue;
    vocab[w] = next_id++;
  }

  const auto bos_piece = ojson{{"SpecialToken", {{"id", specials.bos}, {"type_id", 0}}}};
  const auto seq = [](const char* id, int type_id) {
    return ojson{{"Sequence", {{"id", id}, {"type_id", type_id}}}};
  };
  ojson post = {
      {"type", "TemplateProcessing"},
      {"single", ojson::array({bos_piece, seq("A", 0)})},
      {"pair", ojson::array({bos_piece, seq("A", 0), seq("B", 1)})},
      {"special_tokens",
       {{specials.bos,
         {{"id", specials.bos},
          {"ids", ojson::array({1})},
          {"tokens", ojson::array({specials.bos})}}}}},
  };
  ojson root = {
      {"version", "1.0"},
      {"truncation", nullptr},
      {"padding", nullptr},
      {"added_tokens", added},
      {"normalizer", nullptr},
      {"pre_tokenizer", {{"type", "WhitespaceSplit"}}},
      {"post_processor", post},
      {"decoder", nullptr},
      {"model", {{"type", "WordLevel"}, {"vocab", vocab}, {"unk_token", specials.unk}}},
  };
  return root.dump(2) + "\n";
}

absl::Status WriteWordLevelTokenizerJson(const std::string& path,
                                         const std::vector<std::string>& words,
                                         const WordLevelSpecialTokens& specials) {
  auto text = BuildWordLevelTokenizerJson(words, specials);
  if (!text.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": ", text.status().message()));
  }
  std::error_code ec;
  const auto parent = std::filesystem::path(path).parent_path();
  if (!parent.empty()) std::filesystem::create_directories(parent, ec);
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) return absl::PermissionDeniedError(absl::StrCat(path, ": cannot open for writing"));
  out << *text;
  out.close();
  if (!out) return absl::DataLossError(absl::StrCat(path, ": write failed"));
  return absl::OkStatus();
}

}  // namespace viper::models
