// The token models of HF tokenizer.json: BPE (GPT-2 / BART / Llama-3 byte-level, or
// SentencePiece-style with byte_fallback) and WordLevel. A model maps one pre-tokenized word
// to ids and owns the base vocabulary.
#ifndef VIPER_MODELS_TOKENIZERS_BPE_MODEL_H_
#define VIPER_MODELS_TOKENIZERS_BPE_MODEL_H_

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "models/tokenizers/hf_json.h"
#include "nlohmann/json.hpp"

namespace viper::models {

class TokenModel {
 public:
  virtual ~TokenModel() = default;
  // Appends the ids of `word` to `ids`. Thread-safe.
  virtual void Tokenize(absl::string_view word, std::vector<int32_t>* ids) const = 0;
  // -1 when absent.
  virtual int32_t TokenToId(absl::string_view token) const = 0;
  // nullopt when absent.
  virtual std::optional<std::string> IdToToken(int32_t id) const = 0;
  // One past the largest id of the base vocabulary.
  virtual int32_t vocab_size() const = 0;
};

// Shared vocabulary storage: token -> id and id -> token.
class Vocab {
 public:
  // Reads {"token": id, ...}; ids must be non-negative and unique.
  absl::Status Parse(const nlohmann::json& j, const JsonLoc& loc);
  int32_t Find(absl::string_view token) const;
  std::optional<std::string> Token(int32_t id) const;
  int32_t size() const { return static_cast<int32_t>(id_to_token_.size()); }

 private:
  absl::flat_hash_map<std::string, int32_t> token_to_id_;
  std::vector<std::optional<std::string>> id_to_token_;
};

class BpeModel : public TokenModel {
 public:
  // `j` is the "model" object with type "BPE". Merges may be "a b" strings or ["a", "b"] pairs.
  static absl::StatusOr<std::unique_ptr<BpeModel>> Parse(const nlohmann::json& j,
                                                         const JsonLoc& loc);

  void Tokenize(absl::string_view word, std::vector<int32_t>* ids) const override;
  int32_t TokenToId(absl::string_view token) const override { return vocab_.Find(token); }
  std::optional<std::string> IdToToken(int32_t id) const override { return vocab_.Token(id); }
  int32_t vocab_size() const override { return vocab_.size(); }

 private:
  struct Merge {
    int32_t rank;
    int32_t result;
  };
  static uint64_t PairKey(int32_t a, int32_t b) {
    return (static_cast<uint64_t>(static_cast<uint32_t>(a)) << 32) | static_cast<uint32_t>(b);
  }
  // Initial symbols of `word` (characters, with byte fallback / unk handling).
  void InitialSymbols(absl::string_view word, std::vector<int32_t>* symbols) const;
  // Applies merges by rank, leftmost first among equal ranks, as HF's Word::merge_all does.
  void MergeAll(std::vector<int32_t>* symbols) const;

  Vocab vocab_;
  absl::flat_hash_map<uint64_t, Merge> merges_;
  int32_t unk_id_ = -1;
  bool fuse_unk_ = false;
  bool byte_fallback_ = false;
  bool ignore_merges_ = false;
  std::string continuing_subword_prefix_;
  std::string end_of_word_suffix_;
  std::vector<int32_t> byte_ids_;  // "<0xNN>" ids for byte_fallback, -1 when missing.

  // Word -> ids cache; HF keeps one too. Bounded: stops growing once full.
  static constexpr size_t kCacheCapacity = 10000;
  static constexpr size_t kMaxCachedWordBytes = 256;
  mutable absl::Mutex cache_mutex_;
  mutable absl::flat_hash_map<std::string, std::vector<int32_t>> cache_
      ABSL_GUARDED_BY(cache_mutex_);
};

class WordLevelModel : public TokenModel {
 public:
  // `j` is the "model" object with type "WordLevel"; its unk_token must be in the vocab.
  static absl::StatusOr<std::unique_ptr<WordLevelModel>> Parse(const nlohmann::json& j,
                                                               const JsonLoc& loc);

  void Tokenize(absl::string_view word, std::vector<int32_t>* ids) const override;
  int32_t TokenToId(absl::string_view token) const override { return vocab_.Find(token); }
  std::optional<std::string> IdToToken(int32_t id) const override { return vocab_.Token(id); }
  int32_t vocab_size() const override { return vocab_.size(); }

 private:
  Vocab vocab_;
  int32_t unk_id_ = -1;
};

// Dispatches on "type"; anything but BPE / WordLevel is absl::UnimplementedError.
absl::StatusOr<std::unique_ptr<TokenModel>> ParseTokenModel(const nlohmann::json& j,
                                                            const JsonLoc& loc);

}  // namespace viper::models

#endif  // VIPER_MODELS_TOKENIZERS_BPE_MODEL_H_
