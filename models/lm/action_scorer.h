// Scores every admissible action of B prompts with the policy's token log-probabilities.
// Trie mode (the default) encodes each prompt once, keeps its KV cache, and runs the candidates'
// distinct prefixes once each as a token tree against it (cost ~ prompt + distinct prefixes:
// ALFWorld's "go to cabinet 1..6" share "go to cabinet"); shared mode runs every candidate as its
// own row against the cache (cost ~ prompt + K x action); naive mode runs each prompt+candidate as
// its own sequence (the reference for equivalence tests and the benchmark). All three give the
// same numbers. The value comes from the same pass. Works with autograd (training) and under
// NoGradGuard (acting).
#pragma once

#include <torch/torch.h>

#include <cmath>
#include <cstdint>
#include <memory>
#include <vector>

#include "absl/status/statusor.h"
#include "models/lm/llama.h"
#include "models/lm/value_head.h"

namespace viper::models {

enum class ScoreNormalisation { kSum, kTokenMean };
enum class ScoringMode { kTrie, kShared, kNaive };

struct ScoringRequest {
  std::vector<int32_t> prompt;  // token ids, BOS included if the tokenizer adds one
  std::vector<std::vector<int32_t>> candidates;  // each tokenised on its own (with a leading space)
};

struct ScoringOutput {
  torch::Tensor token_logprobs;  // [B, K, M] float32, 0 where masked
  torch::Tensor token_mask;      // bool [B, K, M]
  torch::Tensor candidate_mask;  // bool [B, K]
  torch::Tensor scores;          // [B, K] sum or token-mean; -inf for padding candidates
  torch::Tensor log_probs;       // [B, K] log pi = log_softmax(scores / T); -inf for padding
  torch::Tensor values;          // [B] (undefined without a value head)
  torch::Tensor prompt_hidden;   // [B, H] final hidden state of each prompt's last token
  // Trie and shared modes only: every prompt position's final hidden state [B, L, H], the
  // (right-padded) prompt ids [B, L] and their mask, for a language-model loss on the prompts at no
  // extra pass.
  torch::Tensor prompt_states;
  torch::Tensor prompt_ids;
  torch::Tensor prompt_valid;
  int64_t tokens_processed = 0;  // tokens run through the decoder
};

class ActionScorer {
 public:
  // `temperature` > 0 divides the scores before the softmax: log pi = log_softmax(scores / T).
  // The argmax (greedy play) does not depend on it; sampling, PPO's ratios and its entropy do.
  ActionScorer(std::shared_ptr<LlamaModelImpl> model, ValueHead value_head, ScoreNormalisation norm,
               double temperature = 1.0)
      : model_(std::move(model)), value_head_(std::move(value_head)), norm_(norm), temperature_(temperature) {
    TORCH_CHECK(temperature_ > 0 && std::isfinite(temperature_), "scorer temperature must be finite and > 0");
  }

  // Errors (InvalidArgument naming the prompt/candidate index): empty batch, empty prompt, empty
  // candidate list or candidate, token id outside the vocabulary, prompt + candidate longer than
  // the model's context.
  absl::StatusOr<ScoringOutput> Score(const std::vector<ScoringRequest>& batch,
                                      ScoringMode mode = ScoringMode::kTrie) const;
  // Trie-mode scoring with the prompts given as embeddings [B, L, H] (L = the longest prompt;
  // rows past a prompt's length are ignored) instead of looked up from their ids: the entry point
  // for attributions to input embeddings. The requests' prompt ids give the lengths and are
  // validated as in Score. Differentiable with respect to `prompt_embeds`.
  absl::StatusOr<ScoringOutput> ScoreEmbedded(const torch::Tensor& prompt_embeds,
                                              const std::vector<ScoringRequest>& batch) const;

  LlamaModelImpl& model() const { return *model_; }
  ScoreNormalisation normalisation() const { return norm_; }
  double temperature() const { return temperature_; }

 private:
  absl::Status Validate(const std::vector<ScoringRequest>& batch) const;
  // The prompt pass all shared modes begin with: prompts through the decoder (cache kept), the
  // candidate tensors and masks, and every candidate's first-token log-prob.
  struct PromptPass {
    torch::Device device = torch::kCPU;
    KVCache cache;
    std::vector<int64_t> lengths;  // prompt lengths
    torch::Tensor candidates;      // [B, K, M] token ids, 0 where padded
    torch::Tensor first;           // [B, K] log p(first token | prompt)
  };
  PromptPass EncodePrompts(const std::vector<ScoringRequest>& batch,
                           const torch::Tensor& prompt_embeds, ScoringOutput* out) const;
  // Trie or shared-row mode: the prompt pass, then the candidates' tokens after their first.
  ScoringOutput ScoreSharedPrompt(const std::vector<ScoringRequest>& batch,
                                  const torch::Tensor& prompt_embeds, ScoringMode mode) const;
  // log p of candidate tokens 1..M-1 [B, K, M-1], one row per candidate / one tree node per prefix.
  torch::Tensor RowContinuations(const std::vector<ScoringRequest>& batch, const PromptPass& pass,
                                 ScoringOutput* out) const;
  torch::Tensor TreeContinuations(const std::vector<ScoringRequest>& batch, const PromptPass& pass,
                                  ScoringOutput* out) const;
  ScoringOutput ScoreNaive(const std::vector<ScoringRequest>& batch) const;
  void Finish(ScoringOutput* out) const;

  std::shared_ptr<LlamaModelImpl> model_;
  mutable ValueHead value_head_;  // forward() is non-const in torch modules
  ScoreNormalisation norm_;
  double temperature_ = 1.0;
};

}  // namespace viper::models
