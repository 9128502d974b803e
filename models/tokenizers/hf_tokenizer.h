// Tokenizer for Hugging Face tokenizer.json files: added tokens, normalizer, pre-tokenizer,
// BPE / WordLevel model, post-processor and decoder, with HF tokenizers' semantics.
#ifndef VIPER_MODELS_TOKENIZERS_HF_TOKENIZER_H_
#define VIPER_MODELS_TOKENIZERS_HF_TOKENIZER_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/container/flat_hash_map.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "models/tokenizers/bpe_model.h"
#include "models/tokenizers/hf_processors.h"
#include "models/tokenizers/pretokenizer.h"
#include "models/tokenizers/tokenizer.h"

namespace viper::models {

// Token strings that name BOS / EOS / pad, as tokenizer_config.json gives them. Empty fields
// are guessed from the post-processor and common names (<s>, </s>, <|begin_of_text|>, ...).
struct SpecialTokenNames {
  std::string bos, eos, pad;
};

class HfTokenizer : public Tokenizer {
 public:
  // Reads `path` and, when present beside it, tokenizer_config.json and
  // special_tokens_map.json for the BOS / EOS / pad names.
  static absl::StatusOr<std::unique_ptr<HfTokenizer>> FromFile(const std::string& path);
  // Parses tokenizer.json text; `file` names it in errors.
  static absl::StatusOr<std::unique_ptr<HfTokenizer>> FromJson(absl::string_view json_text,
                                                               const std::string& file,
                                                               const SpecialTokenNames& names);

  std::vector<int32_t> Encode(absl::string_view text, bool add_special_tokens) const override;
  std::string Decode(const std::vector<int32_t>& ids, bool skip_special_tokens) const override;
  std::string IdToToken(int32_t id) const override;
  int32_t TokenToId(absl::string_view token) const override;
  int32_t vocab_size() const override;
  int32_t bos_id() const override { return bos_id_; }
  int32_t eos_id() const override { return eos_id_; }
  int32_t pad_id() const override { return pad_id_; }

  // Whether `id` is an added token marked special.
  bool IsSpecial(int32_t id) const;

 private:
  struct AddedToken {
    int32_t id;
    std::string content;
    bool special, single_word, lstrip, rstrip, normalized;
  };
  // Leftmost-longest matcher over a set of added tokens.
  class AddedMatcher {
   public:
    // `pattern` is the token's content (normalized for normalized tokens).
    void Add(std::string pattern, const AddedToken* token);
    void Finish();  // Sorts candidates longest first.
    // The longest pattern matching at text[pos]; sets *len. Null when none.
    const AddedToken* LongestAt(absl::string_view text, size_t pos, size_t* len) const;
    bool empty() const { return by_first_byte_.empty(); }

   private:
    absl::flat_hash_map<unsigned char, std::vector<std::pair<std::string, const AddedToken*>>>
        by_first_byte_;
  };
  // A piece of text, or an added token found in it.
  struct Piece {
    const AddedToken* token;  // null for text.
    std::string text;
    bool at_start;  // Begins at offset 0 of the original input.
  };

  HfTokenizer() = default;
  absl::Status ParseAddedTokens(const nlohmann::json& j, const JsonLoc& loc);
  absl::Status ResolveSpecialIds(const SpecialTokenNames& names, const std::string& file);
  // HF's AddedVocabulary::find_matches: split `text` on `matcher`'s tokens, honouring
  // single_word / lstrip / rstrip.
  std::vector<Piece> SplitOnAdded(const std::string& text, const AddedMatcher& matcher,
                                  bool at_start) const;
  void EncodeSection(const std::string& text, bool at_start, std::vector<int32_t>* ids) const;

  std::unique_ptr<Normalizer> normalizer_;
  std::unique_ptr<PreTokenizer> pre_tokenizer_;
  std::unique_ptr<TokenModel> model_;
  std::unique_ptr<PostProcessor> post_processor_;
  std::unique_ptr<Decoder> decoder_;
  std::vector<std::unique_ptr<AddedToken>> added_;
  absl::flat_hash_map<int32_t, const AddedToken*> added_by_id_;
  absl::flat_hash_map<std::string, const AddedToken*> added_by_content_;
  AddedMatcher raw_matcher_;         // normalized == false: matched on the input text.
  AddedMatcher normalized_matcher_;  // normalized == true: matched after normalization.
  int32_t bos_id_ = -1, eos_id_ = -1, pad_id_ = -1;
};

}  // namespace viper::models

#endif  // VIPER_MODELS_TOKENIZERS_HF_TOKENIZER_H_
