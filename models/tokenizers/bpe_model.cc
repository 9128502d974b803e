#include "models/tokenizers/bpe_model.h"

#include <algorithm>
#include <cstdint>
#include <functional>
#include <queue>
#include <tuple>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/status_macros.h"
#include "models/tokenizers/tokenizer_text.h"

namespace viper::models {

using json = nlohmann::json;

absl::Status Vocab::Parse(const json& j, const JsonLoc& loc) {
  if (!j.is_object()) return JsonError(loc, "expected an object of token -> id");
  token_to_id_.reserve(j.size());
  int64_t max_id = -1;
  for (auto it = j.begin(); it != j.end(); ++it) {
    if (!it.value().is_number_integer() || it.value().get<int64_t>() < 0 ||
        it.value().get<int64_t>() > INT32_MAX) {
      return JsonError(loc.Field(it.key()), "expected a non-negative integer id");
    }
    const int64_t id = it.value().get<int64_t>();
    token_to_id_[it.key()] = static_cast<int32_t>(id);
    max_id = std::max(max_id, id);
  }
  id_to_token_.assign(max_id + 1, std::nullopt);
  for (const auto& [token, id] : token_to_id_) {
    if (id_to_token_[id].has_value()) {
      return JsonError(loc.Field(token),
                       absl::StrCat("id ", id, " is also used by \"", *id_to_token_[id], "\""));
    }
    id_to_token_[id] = token;
  }
  return absl::OkStatus();
}

int32_t Vocab::Find(absl::string_view token) const {
  auto it = token_to_id_.find(token);
  return it == token_to_id_.end() ? -1 : it->second;
}

std::optional<std::string> Vocab::Token(int32_t id) const {
  if (id < 0 || id >= size()) return std::nullopt;
  return id_to_token_[id];
}

absl::StatusOr<std::unique_ptr<BpeModel>> BpeModel::Parse(const json& j, const JsonLoc& loc) {
  auto model = std::unique_ptr<BpeModel>(new BpeModel());
  if (!j.contains("vocab")) return JsonError(loc.Field("vocab"), "missing");
  VIPER_RETURN_IF_ERROR(model->vocab_.Parse(j["vocab"], loc.Field("vocab")));

  if (j.contains("dropout") && !j["dropout"].is_null() &&
      !(j["dropout"].is_number() && j["dropout"].get<double>() == 0.0)) {
    return JsonUnimplemented(loc.Field("dropout"), "BPE dropout (training only)");
  }
  VIPER_ASSIGN_OR_RETURN(std::string unk, JsonOptString(j, "unk_token", loc, ""));
  if (!unk.empty()) {
    model->unk_id_ = model->vocab_.Find(unk);
    if (model->unk_id_ < 0) {
      return JsonError(loc.Field("unk_token"), absl::StrCat("\"", unk, "\" is not in the vocab"));
    }
  }
  VIPER_ASSIGN_OR_RETURN(model->fuse_unk_, JsonOptBool(j, "fuse_unk", loc, false));
  VIPER_ASSIGN_OR_RETURN(model->byte_fallback_, JsonOptBool(j, "byte_fallback", loc, false));
  VIPER_ASSIGN_OR_RETURN(model->ignore_merges_, JsonOptBool(j, "ignore_merges", loc, false));
  VIPER_ASSIGN_OR_RETURN(model->continuing_subword_prefix_,
                         JsonOptString(j, "continuing_subword_prefix", loc, ""));
  VIPER_ASSIGN_OR_RETURN(model->end_of_word_suffix_,
                         JsonOptString(j, "end_of_word_suffix", loc, ""));
  model->byte_ids_.assign(256, -1);
  for (int b = 0; b < 256; ++b) {
    model->byte_ids_[b] = model->vocab_.Find(absl::StrFormat("<0x%02X>", b));
  }

  const JsonLoc merges_loc = loc.Field("merges");
  if (!j.contains("merges") || !j["merges"].is_array()) {
    return JsonError(merges_loc, "expected an array of merges");
  }
  const json& merges = j["merges"];
  model->merges_.reserve(merges.size());
  const size_t prefix_len = model->continuing_subword_prefix_.size();
  for (size_t i = 0; i < merges.size(); ++i) {
    std::string left, right;
    const json& m = merges[i];
    if (m.is_string()) {
      // Legacy form "left right"; tokens never contain a plain space.
      const std::string s = m.get<std::string>();
      const size_t space = s.find(' ');
      if (space == std::string::npos || s.find(' ', space + 1) != std::string::npos) {
        return JsonError(merges_loc.Index(i),
                         absl::StrCat("expected \"left right\", got \"", s, "\""));
      }
      left = s.substr(0, space);
      right = s.substr(space + 1);
    } else if (m.is_array() && m.size() == 2 && m[0].is_string() && m[1].is_string()) {
      left = m[0].get<std::string>();
      right = m[1].get<std::string>();
    } else {
      return JsonError(merges_loc.Index(i), "expected \"left right\" or [\"left\", \"right\"]");
    }
    const int32_t a = model->vocab_.Find(left), b = model->vocab_.Find(right);
    std::string merged = left;
    if (prefix_len > 0 && right.compare(0, prefix_len, model->continuing_subword_prefix_) == 0) {
      merged.append(right, prefix_len);
    } else {
      merged += right;
    }
    const int32_t c = model->vocab_.Find(merged);
    if (a < 0 || b < 0 || c < 0) {
      return JsonError(
          merges_loc.Index(i),
          absl::StrCat("merge of \"", left, "\" and \"", right, "\" uses token \"",
                       a < 0 ? left : (b < 0 ? right : merged), "\" that is not in model.vocab"));
    }
    // A repeated pair keeps its last rank, as HF's map insertion does.
    model->merges_[PairKey(a, b)] = Merge{static_cast<int32_t>(i), c};
  }
  return model;
}

void BpeModel::InitialSymbols(absl::string_view word, std::vector<int32_t>* symbols) const {
  const std::vector<absl::string_view> chars = SplitUtf8Chars(word);
  bool pending_unk = false;
  std::string piece;
  for (size_t i = 0; i < chars.size(); ++i) {
    piece.clear();
    if (i > 0) piece += continuing_subword_prefix_;
    piece.append(chars[i].data(), chars[i].size());
    if (i + 1 == chars.size()) piece += end_of_word_suffix_;
    const int32_t id = vocab_.Find(piece);
    if (id >= 0) {
      if (pending_unk) symbols->push_back(unk_id_);
      pending_unk = false;
      symbols->push_back(id);
      continue;
    }
    if (byte_fallback_) {
      bool all_bytes = true;
      for (unsigned char b : piece) all_bytes = all_bytes && byte_ids_[b] >= 0;
      if (all_bytes) {
        if (pending_unk) symbols->push_back(unk_id_);
        pending_unk = false;
        for (unsigned char b : piece) symbols->push_back(byte_ids_[b]);
        continue;
      }
    }
    if (unk_id_ >= 0) {
      // fuse_unk folds a run of unknown characters into one <unk>.
      if (pending_unk && !fuse_unk_) symbols->push_back(unk_id_);
      pending_unk = true;
    }
    // Without an unk token HF drops the character.
  }
  if (pending_unk) symbols->push_back(unk_id_);
}

void BpeModel::MergeAll(std::vector<int32_t>* symbols) const {
  const int n = static_cast<int>(symbols->size());
  if (n < 2) return;
  std::vector<int32_t>& c = *symbols;
  std::vector<int> prev(n), next(n);
  std::vector<bool> alive(n, true);
  for (int i = 0; i < n; ++i) {
    prev[i] = i - 1;
    next[i] = i + 1 < n ? i + 1 : -1;
  }
  // (rank, pos, new id); smallest rank first, then leftmost.
  using Entry = std::tuple<int32_t, int, int32_t>;
  std::priority_queue<Entry, std::vector<Entry>, std::greater<Entry>> queue;
  const auto push = [&](int pos) {
    if (pos < 0 || next[pos] < 0) return;
    auto it = merges_.find(PairKey(c[pos], c[next[pos]]));
    if (it != merges_.end()) queue.emplace(it->second.rank, pos, it->second.result);
  };
  for (int i = 0; i + 1 < n; ++i) push(i);
  while (!queue.empty()) {
    const auto [rank, pos, result] = queue.top();
    queue.pop();
    if (!alive[pos] || next[pos] < 0) continue;
    const int right = next[pos];
    auto it = merges_.find(PairKey(c[pos], c[right]));
    if (it == merges_.end() || it->second.result != result) continue;  // Stale entry.
    c[pos] = result;
    alive[right] = false;
    next[pos] = next[right];
    if (next[right] >= 0) prev[next[right]] = pos;
    push(prev[pos]);
    push(pos);
  }
  std::vector<int32_t> merged;
  for (int i = 0; i >= 0; i = next[i]) merged.push_back(c[i]);
  *symbols = std::move(merged);
}

void BpeModel::Tokenize(absl::string_view word, std::vector<int32_t>* ids) const {
  if (word.empty()) return;
  if (ignore_merges_) {
    const int32_t id = vocab_.Find(word);
    if (id >= 0) {
      ids->push_back(id);
      return;
    }
  }
  const bool cacheable = word.size() <= kMaxCachedWordBytes;
  if (cacheable) {
    absl::ReaderMutexLock lock(&cache_mutex_);
    auto it = cache_.find(word);
    if (it != cache_.end()) {
      ids->insert(ids->end(), it->second.begin(), it->second.end());
      return;
    }
  }
  std::vector<int32_t> symbols;
  InitialSymbols(word, &symbols);
  MergeAll(&symbols);
  ids->insert(ids->end(), symbols.begin(), symbols.end());
  if (cacheable) {
    absl::MutexLock lock(&cache_mutex_);
    if (cache_.size() < kCacheCapacity) cache_.emplace(word, std::move(symbols));
  }
}

absl::StatusOr<std::unique_ptr<WordLevelModel>> WordLevelModel::Parse(const json& j,
                                                                      const JsonLoc& loc) {
  auto model = std::unique_ptr<WordLevelModel>(new WordLevelModel());
  if (!j.contains("vocab")) return JsonError(loc.Field("vocab"), "missing");
  VIPER_RETURN_IF_ERROR(model->vocab_.Parse(j["vocab"], loc.Field("vocab")));
  VIPER_ASSIGN_OR_RETURN(std::string unk, JsonString(j, "unk_token", loc));
  model->unk_id_ = model->vocab_.Find(unk);
  if (model->unk_id_ < 0) {
    return JsonError(loc.Field("unk_token"), absl::StrCat("\"", unk, "\" is not in the vocab"));
  }
  return model;
}

void WordLevelModel::Tokenize(absl::string_view word, std::vector<int32_t>* ids) const {
  if (word.empty()) return;
  const int32_t id = vocab_.Find(word);
  ids->push_back(id >= 0 ? id : unk_id_);
}

absl::StatusOr<std::unique_ptr<TokenModel>> ParseTokenModel(const json& j, const JsonLoc& loc) {
  if (!j.is_object()) return JsonError(loc, "expected an object");
  std::string type;
  if (j.contains("type")) {
    VIPER_ASSIGN_OR_RETURN(type, JsonString(j, "type", loc));
  } else if (j.contains("merges")) {
    type = "BPE";  // Very old files omit the tag.
  }
  if (type == "BPE") {
    VIPER_ASSIGN_OR_RETURN(auto model, BpeModel::Parse(j, loc));
    return std::unique_ptr<TokenModel>(std::move(model));
  }
  if (type == "WordLevel") {
    VIPER_ASSIGN_OR_RETURN(auto model, WordLevelModel::Parse(j, loc));
    return std::unique_ptr<TokenModel>(std::move(model));
  }
  return JsonUnimplemented(loc.Field("type"),
                           absl::StrCat("model \"", type.empty() ? "<untyped>" : type, "\""));
}

}  // namespace viper::models
