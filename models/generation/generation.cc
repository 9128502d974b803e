#include "models/generation/generation.h"

#include <algorithm>
#include <cmath>
#include <exception>
#include <limits>
#include <string>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/validation.h"

// Semantics follow transformers 4.4x generate() for an encoder-decoder model:
//  * Every row starts as [decoder_start_token_id]; the logits processors see that token too
//    (repetition penalty and n-gram bans count it, forced BOS fires while the row has length 1).
//  * Processor order is HF's: repetition penalty, no-repeat n-grams, forced BOS, forced EOS.
//  * Greedy applies the processors to the raw logits and takes the argmax. Beam search, like HF's
//    _beam_search, applies them to log_softmax(logits), then adds the running beam scores.
//  * Beam hypotheses are scored sum_logprobs / generated_len^length_penalty, where generated_len
//    counts the generated tokens: for a beam that emits EOS at step k it is k (EOS included; this
//    equals hyp.shape[-1] of the stored hypothesis, which holds decoder_start but not EOS), for a
//    beam still open after max_new_tokens it is max_new_tokens.
//  * Token tensors passed to the stepper (last_tokens, row_indices) are int64 on the CPU.
namespace viper::models {
namespace {

constexpr float kNegInf = -std::numeric_limits<float>::infinity();
// HF masks beams 1.. of each input at the first step so that only one copy of the identical
// start rows is expanded.
constexpr float kInactiveBeamScore = -1e9f;

using Rows = std::vector<std::vector<int64_t>>;

// Rows of equal length -> int64 [R, t] on `device`.
torch::Tensor RowsToTensor(const Rows& rows, const torch::Device& device) {
  const int64_t r = static_cast<int64_t>(rows.size());
  const int64_t t = rows.empty() ? 0 : static_cast<int64_t>(rows[0].size());
  auto out = torch::empty({r, t}, torch::kInt64);
  auto acc = out.accessor<int64_t, 2>();
  for (int64_t i = 0; i < r; ++i) {
    for (int64_t j = 0; j < t; ++j) acc[i][j] = rows[i][j];
  }
  return out.to(device);
}

Rows TensorToRows(const torch::Tensor& sequences) {
  auto cpu = sequences.to(torch::kCPU, torch::kInt64).contiguous();
  Rows rows(cpu.size(0));
  auto acc = cpu.accessor<int64_t, 2>();
  for (int64_t i = 0; i < cpu.size(0); ++i) {
    rows[i].assign(acc[i].data(), acc[i].data() + cpu.size(1));
  }
  return rows;
}

torch::Tensor TokensToTensor(const std::vector<int64_t>& tokens) {
  return torch::tensor(tokens, torch::kInt64);
}

// Tokens that would complete an n-gram already present in `row` (HF's _get_ngrams +
// _get_generated_ngrams): the last n-1 tokens are the prefix, every earlier occurrence of that
// prefix bans the token that followed it.
std::vector<int64_t> BannedTokens(const std::vector<int64_t>& row, int n) {
  std::vector<int64_t> banned;
  const int64_t len = static_cast<int64_t>(row.size());
  if (n <= 0 || len + 1 < n) return banned;
  const int64_t prefix_start = len - (n - 1);
  for (int64_t i = 0; i + n <= len; ++i) {
    bool match = true;
    for (int k = 0; k < n - 1 && match; ++k) match = row[i + k] == row[prefix_start + k];
    if (match) banned.push_back(row[i + n - 1]);
  }
  return banned;
}

void BanRows(torch::Tensor& logits, const Rows& rows, int n) {
  std::vector<int64_t> row_idx, tok_idx;
  for (size_t r = 0; r < rows.size(); ++r) {
    for (int64_t tok : BannedTokens(rows[r], n)) {
      row_idx.push_back(static_cast<int64_t>(r));
      tok_idx.push_back(tok);
    }
  }
  if (row_idx.empty()) return;
  const auto device = logits.device();
  logits.index_put_({TokensToTensor(row_idx).to(device), TokensToTensor(tok_idx).to(device)},
                    torch::tensor(kNegInf, logits.options()));
}

// The logits processors in HF's order. `rows` are the token histories, decoder_start included.
void ApplyProcessors(torch::Tensor& scores, const Rows& rows, const GenerationOptions& o) {
  if (o.repetition_penalty != 1.0) {
    ApplyRepetitionPenalty(scores, RowsToTensor(rows, scores.device()), o.repetition_penalty);
  }
  if (o.no_repeat_ngram_size > 0) BanRows(scores, rows, o.no_repeat_ngram_size);
  // Forced BOS and EOS: everything -inf, the forced token 0. BOS at length 1; EOS at HF's
  // max_length - 1 = (1 + max_new_tokens) - 1, i.e. for the last token allowed.
  const size_t len = rows.empty() ? 0 : rows[0].size();
  auto force = [&](int64_t tok) {
    scores.fill_(kNegInf);
    scores.select(1, tok).fill_(0.0);
  };
  if (o.forced_bos_token_id >= 0 && len == 1) force(o.forced_bos_token_id);
  if (o.forced_eos_token_id >= 0 && len == static_cast<size_t>(o.max_new_tokens)) {
    force(o.forced_eos_token_id);
  }
}

absl::Status CheckLogits(const torch::Tensor& logits, int64_t rows, int64_t* vocab,
                         const GenerationOptions& o) {
  if (!logits.defined() || logits.dim() != 2 || logits.size(0) != rows) {
    return absl::InternalError(
        absl::StrCat("generation: stepper must return logits [", rows, ", V], got [",
                     logits.defined() ? absl::StrJoin(logits.sizes(), ", ") : "undefined", "]"));
  }
  if (*vocab < 0) {
    *vocab = logits.size(1);
    if (*vocab < 2) {
      return absl::InvalidArgumentError(
          absl::StrCat("generation: vocabulary of ", *vocab, " tokens is too small"));
    }
    // The ids index the logits (processors) or are fed back to the stepper.
    const std::pair<const char*, int64_t> ids[] = {
        {"decoder_start_token_id", o.decoder_start_token_id},
        {"eos_token_id", o.eos_token_id},
        {"pad_token_id", o.pad_token_id},
        {"forced_bos_token_id", o.forced_bos_token_id},
        {"forced_eos_token_id", o.forced_eos_token_id}};
    for (const auto& [name, id] : ids) {
      if (id >= *vocab) {
        return absl::InvalidArgumentError(absl::StrCat(
            "generation: ", name, " ", id, " is outside the vocabulary of ", *vocab, " tokens"));
      }
    }
  } else if (logits.size(1) != *vocab) {
    return absl::InternalError(absl::StrCat("generation: stepper changed vocabulary size from ",
                                            *vocab, " to ", logits.size(1)));
  }
  return absl::OkStatus();
}

// Generated ids of a stored row: without decoder_start, cut at the first EOS.
std::vector<int64_t> Strip(const std::vector<int64_t>& row, int64_t eos) {
  std::vector<int64_t> out;
  for (size_t i = 1; i < row.size() && row[i] != eos; ++i) out.push_back(row[i]);
  return out;
}

absl::StatusOr<std::vector<std::vector<int64_t>>> Greedy(DecoderStepper& stepper, int64_t batch,
                                                         const GenerationOptions& o) {
  Rows rows(batch, std::vector<int64_t>{o.decoder_start_token_id});
  std::vector<bool> unfinished(batch, true);
  std::vector<int64_t> last(batch, o.decoder_start_token_id);
  int64_t vocab = -1;
  for (int step = 1; step <= o.max_new_tokens; ++step) {
    torch::Tensor logits = stepper.Step(TokensToTensor(last));
    if (auto s = CheckLogits(logits, batch, &vocab, o); !s.ok()) return s;
    // A copy: the processors work in place and must not touch the stepper's tensor.
    auto scores = logits.to(torch::kFloat32, /*non_blocking=*/false, /*copy=*/true);
    ApplyProcessors(scores, rows, o);
    auto next = scores.argmax(-1).to(torch::kCPU, torch::kInt64).contiguous();
    const int64_t* next_ptr = next.data_ptr<int64_t>();
    bool any_unfinished = false;
    for (int64_t r = 0; r < batch; ++r) {
      // Finished rows keep being stepped, fed pad, as HF does.
      const int64_t tok = unfinished[r] ? next_ptr[r] : o.pad_token_id;
      rows[r].push_back(tok);
      last[r] = tok;
      if (unfinished[r] && tok == o.eos_token_id) unfinished[r] = false;
      any_unfinished = any_unfinished || unfinished[r];
    }
    if (!any_unfinished) break;
  }
  std::vector<std::vector<int64_t>> out;
  out.reserve(batch);
  for (const auto& row : rows) out.push_back(Strip(row, o.eos_token_id));
  return out;
}

// Finished hypotheses of one input (HF's BeamHypotheses), keeping the best num_beams.
class BeamHypotheses {
 public:
  BeamHypotheses(int num_beams, double length_penalty, bool early_stopping)
      : num_beams_(num_beams), length_penalty_(length_penalty), early_stopping_(early_stopping) {}

  void Add(const std::vector<int64_t>& tokens, double sum_logprobs, int64_t generated_len) {
    const double score =
        sum_logprobs / std::pow(static_cast<double>(generated_len), length_penalty_);
    if (size() >= num_beams_ && !(score > worst_score_)) return;
    beams_.push_back({score, tokens});
    if (size() > num_beams_) {
      // Drop the lowest (score, insertion index), exactly as HF's sorted() does.
      std::vector<std::pair<double, size_t>> order;
      for (size_t i = 0; i < beams_.size(); ++i) order.emplace_back(beams_[i].score, i);
      std::sort(order.begin(), order.end());
      beams_.erase(beams_.begin() + static_cast<std::ptrdiff_t>(order[0].second));
      worst_score_ = order[1].first;
    } else {
      worst_score_ = std::min(score, worst_score_);
    }
  }

  // `generated_len` counts the tokens generated so far including the current step.
  bool IsDone(double best_sum_logprobs, int64_t generated_len) const {
    if (size() < num_beams_) return false;
    if (early_stopping_) return true;
    // early_stopping=False: HF's heuristic, the best open beam normalised at the current length.
    const double best =
        best_sum_logprobs / std::pow(static_cast<double>(generated_len), length_penalty_);
    return worst_score_ >= best;
  }

  // Highest score; among ties the last added, like HF's stable sort followed by pop().
  const std::vector<int64_t>& Best() const {
    size_t best = 0;
    for (size_t i = 1; i < beams_.size(); ++i) {
      if (beams_[i].score >= beams_[best].score) best = i;
    }
    return beams_[best].tokens;
  }

  int size() const { return static_cast<int>(beams_.size()); }

 private:
  struct Hypothesis {
    double score;
    std::vector<int64_t> tokens;  // decoder_start included, EOS not
  };
  int num_beams_;
  double length_penalty_;
  bool early_stopping_;
  double worst_score_ = 1e9;
  std::vector<Hypothesis> beams_;
};

absl::StatusOr<std::vector<std::vector<int64_t>>> Beam(DecoderStepper& stepper, int64_t batch,
                                                       const GenerationOptions& o) {
  const int64_t k = o.num_beams;
  const int64_t num_rows = batch * k;
  Rows rows(num_rows, std::vector<int64_t>{o.decoder_start_token_id});
  std::vector<int64_t> last(num_rows, o.decoder_start_token_id);
  std::vector<float> beam_scores(num_rows, 0.0f);
  for (int64_t r = 0; r < num_rows; ++r) {
    if (r % k != 0) beam_scores[r] = kInactiveBeamScore;
  }
  std::vector<BeamHypotheses> hyps(batch,
                                   BeamHypotheses(o.num_beams, o.length_penalty, o.early_stopping));
  std::vector<bool> done(batch, false);
  int64_t vocab = -1;

  for (int step = 1; step <= o.max_new_tokens; ++step) {
    torch::Tensor logits = stepper.Step(TokensToTensor(last));
    if (auto s = CheckLogits(logits, num_rows, &vocab, o); !s.ok()) return s;
    auto scores = torch::log_softmax(logits.to(torch::kFloat32), -1);
    ApplyProcessors(scores, rows, o);
    // float32 throughout, like HF's beam_scores, so sums round the same way.
    auto running = torch::tensor(beam_scores, torch::kFloat32).to(scores.device());
    scores = (scores + running.unsqueeze(1)).view({batch, k * vocab});
    auto [top_scores, top_ids] = scores.topk(2 * k, /*dim=*/1, /*largest=*/true, /*sorted=*/true);
    top_scores = top_scores.to(torch::kCPU).contiguous();
    top_ids = top_ids.to(torch::kCPU, torch::kInt64).contiguous();
    auto s_acc = top_scores.accessor<float, 2>();
    auto i_acc = top_ids.accessor<int64_t, 2>();

    std::vector<int64_t> next_rows(num_rows), next_tokens(num_rows);
    std::vector<float> next_scores(num_rows);
    for (int64_t b = 0; b < batch; ++b) {
      if (done[b]) {
        // HF pads finished inputs; their rows stay in place (HF points them at row 0, which
        // changes nothing observable but would make the stepper copy caches across inputs).
        for (int64_t j = 0; j < k; ++j) {
          next_rows[b * k + j] = b * k + j;
          next_tokens[b * k + j] = o.pad_token_id;
          next_scores[b * k + j] = 0.0f;
        }
        continue;
      }
      int64_t filled = 0;
      for (int64_t rank = 0; rank < 2 * k && filled < k; ++rank) {
        const float score = s_acc[b][rank];
        const int64_t row = b * k + i_acc[b][rank] / vocab;
        const int64_t tok = i_acc[b][rank] % vocab;
        if (tok == o.eos_token_id) {
          // Only an EOS among the top num_beams candidates ends a hypothesis.
          if (rank < k) hyps[b].Add(rows[row], score, /*generated_len=*/step);
          continue;
        }
        next_rows[b * k + filled] = row;
        next_tokens[b * k + filled] = tok;
        next_scores[b * k + filled] = score;
        ++filled;
      }
      if (filled < k) {
        return absl::InternalError("generation: fewer than num_beams non-EOS candidates");
      }
      done[b] = hyps[b].IsDone(s_acc[b][0], /*generated_len=*/step);
    }

    Rows next(num_rows);
    bool identity = true;
    for (int64_t r = 0; r < num_rows; ++r) {
      next[r] = rows[next_rows[r]];
      next[r].push_back(next_tokens[r]);
      identity = identity && next_rows[r] == r;
    }
    rows = std::move(next);
    beam_scores = std::move(next_scores);
    last = next_tokens;
    const bool all_done = std::all_of(done.begin(), done.end(), [](bool d) { return d; });
    if (all_done || step == o.max_new_tokens) break;
    // Only before another Step: after the last one the caches are not needed any more.
    if (!identity) stepper.Reorder(TokensToTensor(next_rows));
  }

  // Inputs still open at max_new_tokens: their beams become hypotheses too.
  std::vector<std::vector<int64_t>> out;
  out.reserve(batch);
  for (int64_t b = 0; b < batch; ++b) {
    if (!done[b]) {
      for (int64_t j = 0; j < k; ++j) {
        const auto& row = rows[b * k + j];
        hyps[b].Add(row, beam_scores[b * k + j],
                    /*generated_len=*/static_cast<int64_t>(row.size()) - 1);
      }
    }
    out.push_back(Strip(hyps[b].Best(), o.eos_token_id));
  }
  return out;
}

}  // namespace

absl::Status GenerationOptions::Validate() const {
  if (max_new_tokens < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("generation: max_new_tokens must be >= 1, got ", max_new_tokens));
  }
  if (num_beams < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("generation: num_beams must be >= 1, got ", num_beams));
  }
  if (!IsFinitePositive(repetition_penalty)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "generation: repetition_penalty must be a finite number > 0, got ", repetition_penalty));
  }
  if (no_repeat_ngram_size < 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "generation: no_repeat_ngram_size must be >= 0 (0 = off), got ", no_repeat_ngram_size));
  }
  if (!std::isfinite(length_penalty)) {
    return absl::InvalidArgumentError(
        absl::StrCat("generation: length_penalty must be finite, got ", length_penalty));
  }
  if (decoder_start_token_id < 0 || eos_token_id < 0 || pad_token_id < 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "generation: decoder_start_token_id, eos_token_id and pad_token_id must be >= 0, got ",
        decoder_start_token_id, ", ", eos_token_id, ", ", pad_token_id));
  }
  if (forced_bos_token_id < -1 || forced_eos_token_id < -1) {
    return absl::InvalidArgumentError(
        absl::StrCat("generation: forced_bos_token_id and forced_eos_token_id must be >= 0 or -1 "
                     "(none), got ",
                     forced_bos_token_id, ", ", forced_eos_token_id));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::vector<std::vector<int64_t>>> Generate(DecoderStepper& stepper, int64_t batch,
                                                           const GenerationOptions& options) {
  if (auto s = options.Validate(); !s.ok()) return s;
  if (batch < 1) {
    return absl::InvalidArgumentError(absl::StrCat("generation: batch must be >= 1, got ", batch));
  }
  const int64_t want = batch * options.num_beams;
  if (stepper.rows() != want) {
    return absl::InvalidArgumentError(
        absl::StrCat("generation: stepper has ", stepper.rows(), " rows, expected batch (", batch,
                     ") x num_beams (", options.num_beams, ") = ", want));
  }
  torch::NoGradGuard no_grad;
  try {
    return options.num_beams == 1 ? Greedy(stepper, batch, options) : Beam(stepper, batch, options);
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("generation: ", e.what()));
  }
}

void ApplyRepetitionPenalty(torch::Tensor& logits, const torch::Tensor& sequences, double penalty) {
  if (sequences.numel() == 0) return;
  auto index = sequences.to(logits.device(), torch::kInt64);
  auto picked = logits.gather(1, index);
  // Duplicated ids gather the same original value, so each token is penalised once.
  picked = torch::where(picked < 0, picked * penalty, picked / penalty);
  logits.scatter_(1, index, picked);
}

void BanRepeatedNgrams(torch::Tensor& logits, const torch::Tensor& sequences, int n) {
  if (n <= 0 || sequences.numel() == 0) return;
  BanRows(logits, TensorToRows(sequences), n);
}

}  // namespace viper::models
