// The embedded default policy: a tiny Llama-architecture model with a WordLevel tokenizer.json
// built from the household environment's own texts, randomly initialised, written as a Hugging
// Face folder that Policy::Load reads exactly like a real checkpoint.
#pragma once

#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"

namespace viper::agent {

struct TinyPolicyShape {
  int64_t hidden_size = 128;
  int64_t num_layers = 2;
  int64_t num_heads = 4;
  int64_t num_kv_heads = 2;
  int64_t intermediate_size = 384;
  bool tie_word_embeddings = true;
};

// Pieces the Whitespace pre-tokenizer makes of `text`: runs of [A-Za-z0-9_] and runs of other
// non-space characters ("in/on" -> "in", "/", "on").
std::vector<std::string> WordPieces(absl::string_view text);

// Words of the environment's texts: goals, admissible commands, feedback and ground-truth
// descriptions of expert and random episodes over the first `games` train games, plus the
// prompt's tags and instance numbers 1..99. Sorted, distinct.
std::vector<std::string> HouseholdVocabulary(int games = 400);

// Writes config.json, model.safetensors and tokenizer.json (WordLevel, Whitespace pre-tokenizer,
// BOS first) to `dir`.
absl::Status CreateTinyPolicy(const std::string& dir, const std::vector<std::string>& vocabulary,
                              const TinyPolicyShape& shape, uint64_t seed);

}  // namespace viper::agent
