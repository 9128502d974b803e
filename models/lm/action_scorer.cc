#include "models/lm/action_scorer.h"

#include <algorithm>
#include <limits>

#include "absl/container/flat_hash_map.h"
#include "absl/strings/str_cat.h"

namespace viper::models {
namespace {

constexpr int64_t kNaiveChunk = 32;

torch::Tensor ToTensor(const std::vector<int64_t>& data, std::vector<int64_t> shape,
                       torch::Device device) {
  return torch::tensor(data, torch::kInt64).reshape(shape).to(device);
}

// log p(target) from hidden states, without materialising a full log_softmax twice.
torch::Tensor TokenLogProbs(const LlamaModelImpl& model, const torch::Tensor& hidden,
                            const torch::Tensor& targets) {
  auto logits = model.Logits(hidden).to(torch::kFloat32);
  auto picked = logits.gather(-1, targets.unsqueeze(-1)).squeeze(-1);
  return picked - torch::logsumexp(logits, -1);
}

}  // namespace

absl::Status ActionScorer::Validate(const std::vector<ScoringRequest>& batch) const {
  if (batch.empty()) return absl::InvalidArgumentError("scoring: empty batch");
  const int64_t vocab = model_->config().vocab_size;
  const int64_t context = model_->config().max_position_embeddings;
  auto check_ids = [&](const std::vector<int32_t>& ids, const std::string& what) -> absl::Status {
    for (int32_t id : ids) {
      if (id < 0 || id >= vocab) {
        return absl::InvalidArgumentError(absl::StrCat("scoring: ", what, " has token id ", id,
                                                       " outside the vocabulary (0..", vocab - 1,
                                                       ")"));
      }
    }
    return absl::OkStatus();
  };
  for (size_t b = 0; b < batch.size(); ++b) {
    const auto& r = batch[b];
    if (r.prompt.empty())
      return absl::InvalidArgumentError(absl::StrCat("scoring: prompt ", b, " is empty"));
    if (r.candidates.empty())
      return absl::InvalidArgumentError(absl::StrCat("scoring: prompt ", b, " has no candidates"));
    if (absl::Status s = check_ids(r.prompt, absl::StrCat("prompt ", b)); !s.ok()) return s;
    for (size_t k = 0; k < r.candidates.size(); ++k) {
      const auto& c = r.candidates[k];
      if (c.empty())
        return absl::InvalidArgumentError(
            absl::StrCat("scoring: prompt ", b, " candidate ", k, " is empty"));
      if (static_cast<int64_t>(r.prompt.size() + c.size()) > context) {
        return absl::InvalidArgumentError(absl::StrCat(
            "scoring: prompt ", b, " + candidate ", k, " is ", r.prompt.size() + c.size(),
            " tokens, longer than the context (", context, ")"));
      }
      if (absl::Status s = check_ids(c, absl::StrCat("prompt ", b, " candidate ", k)); !s.ok())
        return s;
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<ScoringOutput> ActionScorer::Score(const std::vector<ScoringRequest>& batch,
                                                  ScoringMode mode) const {
  if (absl::Status s = Validate(batch); !s.ok()) return s;
  ScoringOutput out =
      mode == ScoringMode::kNaive ? ScoreNaive(batch) : ScoreSharedPrompt(batch, {}, mode);
  Finish(&out);
  return out;
}

absl::StatusOr<ScoringOutput> ActionScorer::ScoreEmbedded(
    const torch::Tensor& prompt_embeds, const std::vector<ScoringRequest>& batch) const {
  if (absl::Status s = Validate(batch); !s.ok()) return s;
  size_t longest = 0;
  for (const auto& r : batch) longest = std::max(longest, r.prompt.size());
  const int64_t hidden = model_->hidden_size();
  if (!prompt_embeds.defined() || prompt_embeds.dim() != 3 ||
      prompt_embeds.size(0) != static_cast<int64_t>(batch.size()) ||
      prompt_embeds.size(1) != static_cast<int64_t>(longest) || prompt_embeds.size(2) != hidden) {
    return absl::InvalidArgumentError(absl::StrCat(
        "prompt embeddings must be [", batch.size(), ", ", longest, ", ", hidden, "], got ",
        prompt_embeds.defined() ? c10::str(prompt_embeds.sizes()) : "undefined"));
  }
  ScoringOutput out = ScoreSharedPrompt(batch, prompt_embeds, ScoringMode::kTrie);
  Finish(&out);
  return out;
}

ActionScorer::PromptPass ActionScorer::EncodePrompts(const std::vector<ScoringRequest>& batch,
                                                     const torch::Tensor& prompt_embeds,
                                                     ScoringOutput* out) const {
  PromptPass pass;
  pass.device = model_->Embed(torch::zeros({1}, torch::kInt64)).device();
  const int64_t B = batch.size();
  int64_t L = 0;
  for (const auto& r : batch) L = std::max<int64_t>(L, r.prompt.size());
  // Prompts, right-padded.
  std::vector<int64_t> ids(B * L, 0), pos(B * L);
  std::vector<uint8_t> valid(B * L, 0);
  pass.lengths.resize(B);
  for (int64_t b = 0; b < B; ++b) {
    const auto& p = batch[b].prompt;
    for (int64_t t = 0; t < L; ++t) {
      pos[b * L + t] = t;
      if (t < static_cast<int64_t>(p.size())) {
        ids[b * L + t] = p[t];
        valid[b * L + t] = 1;
      }
    }
    pass.lengths[b] = static_cast<int64_t>(p.size());
  }
  auto valid_t =
      torch::from_blob(valid.data(), {B, L}, torch::kUInt8).to(torch::kBool).to(pass.device);
  auto ids_t = ToTensor(ids, {B, L}, pass.device);
  auto embeds = prompt_embeds.defined() ? prompt_embeds : model_->Embed(ids_t);
  auto hidden =
      model_->Forward(embeds, ToTensor(pos, {B, L}, pass.device), valid_t, nullptr, &pass.cache);
  pass.cache.valid = valid_t;
  std::vector<int64_t> last(B);
  for (int64_t b = 0; b < B; ++b) last[b] = pass.lengths[b] - 1;
  auto last_t = ToTensor(last, {B, 1, 1}, pass.device).expand({B, 1, hidden.size(2)});
  out->prompt_hidden = hidden.gather(1, last_t).squeeze(1);  // [B, H]
  out->prompt_states = hidden;
  out->prompt_ids = ids_t;
  out->prompt_valid = valid_t;
  out->tokens_processed = 0;
  for (const auto& r : batch) out->tokens_processed += r.prompt.size();

  // Candidate tokens [B, K, M] and their masks.
  int64_t K = 0, M = 0;
  for (const auto& r : batch) {
    K = std::max<int64_t>(K, r.candidates.size());
    for (const auto& c : r.candidates) M = std::max<int64_t>(M, c.size());
  }
  std::vector<int64_t> cand(B * K * M, 0);
  std::vector<uint8_t> tmask(B * K * M, 0), cmask(B * K, 0);
  for (int64_t b = 0; b < B; ++b) {
    for (size_t k = 0; k < batch[b].candidates.size(); ++k) {
      cmask[b * K + k] = 1;
      const auto& c = batch[b].candidates[k];
      for (size_t j = 0; j < c.size(); ++j) {
        cand[(b * K + k) * M + j] = c[j];
        tmask[(b * K + k) * M + j] = 1;
      }
    }
  }
  pass.candidates = ToTensor(cand, {B, K, M}, pass.device);
  out->token_mask =
      torch::from_blob(tmask.data(), {B, K, M}, torch::kUInt8).to(torch::kBool).to(pass.device);
  out->candidate_mask =
      torch::from_blob(cmask.data(), {B, K}, torch::kUInt8).to(torch::kBool).to(pass.device);

  // First candidate token: predicted by the prompt's last hidden state.
  auto prompt_logits =
      model_->Logits(out->prompt_hidden).to(torch::kFloat32);  // [B, V], once per prompt
  pass.first = prompt_logits.gather(1, pass.candidates.select(2, 0)) -
               torch::logsumexp(prompt_logits, -1, true);  // [B, K]
  return pass;
}

ScoringOutput ActionScorer::ScoreSharedPrompt(const std::vector<ScoringRequest>& batch,
                                              const torch::Tensor& prompt_embeds,
                                              ScoringMode mode) const {
  ScoringOutput out;
  PromptPass pass = EncodePrompts(batch, prompt_embeds, &out);
  auto first = pass.first.unsqueeze(-1);
  if (pass.candidates.size(2) == 1) {  // every candidate is one token: the prompt pass scored it
    out.token_logprobs = first;
  } else {
    auto rest = mode == ScoringMode::kTrie ? TreeContinuations(batch, pass, &out)
                                           : RowContinuations(batch, pass, &out);
    out.token_logprobs = torch::cat({first, rest}, -1);
  }
  return out;
}

torch::Tensor ActionScorer::RowContinuations(const std::vector<ScoringRequest>& batch,
                                             const PromptPass& pass, ScoringOutput* out) const {
  const int64_t B = batch.size(), K = pass.candidates.size(1), M = pass.candidates.size(2);
  // Tokens 0..M-2 of every candidate run against the prompt cache and predict tokens 1..M-1.
  auto in_ids = pass.candidates.narrow(2, 0, M - 1);
  auto in_valid = out->token_mask.narrow(2, 1, M - 1);  // token j is needed iff token j+1 exists
  auto offsets =
      torch::arange(M - 1, torch::TensorOptions().dtype(torch::kInt64).device(pass.device));
  auto lens = ToTensor(pass.lengths, {B, 1, 1}, pass.device);
  auto in_pos = (lens + offsets.view({1, 1, M - 1})).expand({B, K, M - 1}).contiguous();
  auto h = model_->ForwardContinuations(in_ids, in_pos, in_valid, pass.cache);  // [B, K, M-1, H]
  auto rest = TokenLogProbs(*model_, h, pass.candidates.narrow(2, 1, M - 1));
  for (const auto& r : batch) {
    for (const auto& c : r.candidates) out->tokens_processed += c.size() - 1;
  }
  return rest;
}

torch::Tensor ActionScorer::TreeContinuations(const std::vector<ScoringRequest>& batch,
                                              const PromptPass& pass, ScoringOutput* out) const {
  const int64_t B = batch.size(), K = pass.candidates.size(1), M = pass.candidates.size(2);
  // One node per distinct candidate prefix that predicts a further token: candidate k's token j
  // (j >= 1) is predicted by the node of its tokens 0..j-1. "go to cabinet 1" and "go to cabinet 2"
  // share the nodes "go", "go to" and "go to cabinet".
  std::vector<std::vector<int64_t>> node_token(B), node_parent(B), node_depth(B);
  std::vector<int64_t> predictor(B * K * (M - 1),
                                 0);  // node index per (b, k, j - 1); 0 for padding
  int64_t N = 1;
  for (int64_t b = 0; b < B; ++b) {
    absl::flat_hash_map<std::pair<int64_t, int32_t>, int64_t> child;  // (parent, token) -> node
    for (size_t k = 0; k < batch[b].candidates.size(); ++k) {
      const auto& c = batch[b].candidates[k];
      int64_t parent = -1;
      for (size_t j = 0; j + 1 < c.size(); ++j) {
        auto [it, added] =
            child.try_emplace({parent, c[j]}, static_cast<int64_t>(node_token[b].size()));
        if (added) {
          node_token[b].push_back(c[j]);
          node_parent[b].push_back(parent);
          node_depth[b].push_back(static_cast<int64_t>(j));
        }
        parent = it->second;
        predictor[(b * K + static_cast<int64_t>(k)) * (M - 1) + static_cast<int64_t>(j)] = parent;
      }
    }
    N = std::max<int64_t>(N, node_token[b].size());
  }
  std::vector<int64_t> ids(B * N, 0), pos(B * N);
  std::vector<uint8_t> attends(B * N * N, 0);
  for (int64_t b = 0; b < B; ++b) {
    const int64_t n_b = node_token[b].size();
    for (int64_t n = 0; n < N; ++n) {
      uint8_t* row = &attends[(b * N + n) * N];
      row[n] = 1;  // itself (padding nodes too, so no row is empty)
      if (n >= n_b) {
        pos[b * N + n] = pass.lengths[b];
        continue;
      }
      ids[b * N + n] = node_token[b][n];
      pos[b * N + n] = pass.lengths[b] + node_depth[b][n];
      for (int64_t a = node_parent[b][n]; a >= 0; a = node_parent[b][a]) row[a] = 1;
    }
    out->tokens_processed += n_b;
  }
  auto attends_t =
      torch::from_blob(attends.data(), {B, N, N}, torch::kUInt8).to(torch::kBool).to(pass.device);
  auto h = model_->ForwardTree(ToTensor(ids, {B, N}, pass.device),
                               ToTensor(pos, {B, N}, pass.device), attends_t,
                               pass.cache);             // [B, N, H]
  auto logits = model_->Logits(h).to(torch::kFloat32);  // [B, N, V]
  const int64_t V = logits.size(2);
  auto nodes = ToTensor(predictor, {B, K * (M - 1)}, pass.device);
  auto targets = pass.candidates.narrow(2, 1, M - 1).reshape({B, K * (M - 1)});
  auto picked = logits.reshape({B, N * V}).gather(1, nodes * V + targets);
  return (picked - torch::logsumexp(logits, -1).gather(1, nodes)).reshape({B, K, M - 1});
}

ScoringOutput ActionScorer::ScoreNaive(const std::vector<ScoringRequest>& batch) const {
  const torch::Device device = model_->Embed(torch::zeros({1}, torch::kInt64)).device();
  const int64_t B = batch.size();
  int64_t K = 0, M = 0, T = 0, N = 0;
  for (const auto& r : batch) {
    K = std::max<int64_t>(K, r.candidates.size());
    for (const auto& c : r.candidates) {
      M = std::max<int64_t>(M, c.size());
      T = std::max<int64_t>(T, r.prompt.size() + c.size());
      ++N;
    }
  }
  std::vector<int64_t> ids(N * T, 0), pos(N * T);
  std::vector<uint8_t> valid(N * T, 0);
  int64_t n = 0;
  for (const auto& r : batch) {
    for (const auto& c : r.candidates) {
      for (int64_t t = 0; t < T; ++t) pos[n * T + t] = t;
      int64_t t = 0;
      for (int32_t id : r.prompt) {
        ids[n * T + t] = id;
        valid[n * T + t++] = 1;
      }
      for (int32_t id : c) {
        ids[n * T + t] = id;
        valid[n * T + t++] = 1;
      }
      ++n;
    }
  }
  // Sequences in chunks, so memory stays bounded however many candidates there are.
  auto ids_t = ToTensor(ids, {N, T}, device), pos_t = ToTensor(pos, {N, T}, device);
  auto valid_t = torch::from_blob(valid.data(), {N, T}, torch::kUInt8).to(torch::kBool).to(device);
  std::vector<torch::Tensor> chunks;
  for (int64_t s = 0; s < N; s += kNaiveChunk) {
    const int64_t c = std::min(kNaiveChunk, N - s);
    chunks.push_back(model_->Forward(model_->Embed(ids_t.narrow(0, s, c)), pos_t.narrow(0, s, c),
                                     valid_t.narrow(0, s, c), nullptr, nullptr));
  }
  auto hidden = torch::cat(chunks, 0);  // [N, T, H]
  ScoringOutput out;
  out.tokens_processed = 0;
  std::vector<torch::Tensor> rows_logp, prompt_hidden;
  std::vector<uint8_t> tmask(B * K * M, 0), cmask(B * K, 0);
  auto zero_row = torch::zeros({M}, torch::TensorOptions().dtype(torch::kFloat32).device(device));
  n = 0;
  for (int64_t b = 0; b < B; ++b) {
    const auto& r = batch[b];
    const int64_t L = r.prompt.size();
    for (int64_t k = 0; k < K; ++k) {
      if (k >= static_cast<int64_t>(r.candidates.size())) {
        rows_logp.push_back(zero_row);
        continue;
      }
      const auto& c = r.candidates[k];
      const int64_t m = c.size();
      out.tokens_processed += L + m;
      cmask[b * K + k] = 1;
      for (int64_t j = 0; j < m; ++j) tmask[(b * K + k) * M + j] = 1;
      // Positions L-1 .. L+m-2 predict the candidate's tokens.
      auto h = hidden[n].narrow(0, L - 1, m);
      std::vector<int64_t> tgt(c.begin(), c.end());
      auto lp = TokenLogProbs(*model_, h, ToTensor(tgt, {m}, device));
      if (m < M) lp = torch::cat({lp, zero_row.narrow(0, 0, M - m)});
      rows_logp.push_back(lp);
      if (k == 0) prompt_hidden.push_back(hidden[n][L - 1]);
      ++n;
    }
  }
  out.token_logprobs = torch::stack(rows_logp).reshape({B, K, M});
  out.token_mask =
      torch::from_blob(tmask.data(), {B, K, M}, torch::kUInt8).to(torch::kBool).to(device);
  out.candidate_mask =
      torch::from_blob(cmask.data(), {B, K}, torch::kUInt8).to(torch::kBool).to(device);
  out.prompt_hidden = torch::stack(prompt_hidden);
  return out;
}

void ActionScorer::Finish(ScoringOutput* out) const {
  const double neg_inf = -std::numeric_limits<double>::infinity();
  out->token_logprobs = out->token_logprobs.masked_fill(out->token_mask.logical_not(), 0.0);
  auto sums = out->token_logprobs.sum(-1);
  if (norm_ == ScoreNormalisation::kTokenMean) {
    sums = sums / out->token_mask.sum(-1).clamp_min(1).to(torch::kFloat32);
  }
  out->scores = sums.masked_fill(out->candidate_mask.logical_not(), neg_inf);
  out->log_probs = torch::log_softmax(temperature_ == 1.0 ? out->scores : out->scores / temperature_, -1);
  if (value_head_) out->values = value_head_->forward(out->prompt_hidden);
}

}  // namespace viper::models
