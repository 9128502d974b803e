// Autoregressive decoding with Hugging Face generate()'s semantics: greedy and beam search,
// repetition penalty, no-repeat n-grams, forced BOS, max new tokens, EOS handling, padding of
// finished rows. The model side is a DecoderStepper, so the same code drives any decoder with
// a KV cache (Florence-2's BART decoder, later others).
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include <torch/torch.h>

#include "absl/status/statusor.h"

namespace viper::models {

struct GenerationOptions {
  int max_new_tokens = 64;
  int num_beams = 1;                // 1 = greedy
  double repetition_penalty = 1.0;  // HF: logit < 0 multiplied by p, >= 0 divided by p
  int no_repeat_ngram_size = 0;     // 0 = off
  double length_penalty = 1.0;      // beam: score = sum logprob / length^length_penalty
  bool early_stopping = true;       // beam: stop once num_beams hypotheses are finished
  int64_t decoder_start_token_id = 2;
  int64_t forced_bos_token_id = 0;  // -1 = none; forced as the first generated token
  // -1 = none; else forced as token number max_new_tokens (HF's ForcedEOSTokenLogitsProcessor).
  int64_t forced_eos_token_id = -1;
  int64_t eos_token_id = 2;
  int64_t pad_token_id = 1;

  absl::Status Validate() const;
};

// Incremental decoding over R rows (R = batch x beams). Step feeds one token per row and returns
// next-token logits [R, V]; Reorder keeps/duplicates rows (beam search), reordering caches.
class DecoderStepper {
 public:
  virtual ~DecoderStepper() = default;
  virtual int64_t rows() const = 0;
  virtual torch::Tensor Step(const torch::Tensor& last_tokens) = 0;  // int64 [R] -> float [R, V]
  virtual void Reorder(const torch::Tensor& row_indices) = 0;      // int64 [R'] into current rows
};

// Generates for `batch` inputs. The stepper must start with batch * num_beams rows (input b's
// rows contiguous). Returns generated ids per input (without decoder_start; with forced BOS;
// without the final EOS), best beam first.
absl::StatusOr<std::vector<std::vector<int64_t>>> Generate(DecoderStepper& stepper, int64_t batch,
                                                          const GenerationOptions& options);

// The logits processors, exposed for tests: `sequences` [R, t] are each row's tokens so far
// (decoder_start included, as in HF), `logits` [R, V] are modified in place.
void ApplyRepetitionPenalty(torch::Tensor& logits, const torch::Tensor& sequences, double penalty);
void BanRepeatedNgrams(torch::Tensor& logits, const torch::Tensor& sequences, int n);

}  // namespace viper::models
