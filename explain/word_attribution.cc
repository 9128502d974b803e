#include "explain/word_attribution.h"

#include "absl/strings/str_cat.h"
#include "agent/prompt.h"
#include "common/status_macros.h"

namespace viper::explain {

absl::StatusOr<DescriptionFunction> MakeDescriptionFunction(const agent::Policy& policy,
                                                            const agent::Decision& decision,
                                                            int chosen) {
  if (chosen < 0 || chosen >= static_cast<int>(decision.candidates.size())) {
    return absl::InvalidArgumentError(absl::StrCat("chosen action ", chosen, " is outside the ",
                                                   decision.candidates.size(), " candidates"));
  }
  if (decision.description.empty())
    return absl::InvalidArgumentError("the description is empty: nothing to attribute");
  VIPER_ASSIGN_OR_RETURN(models::ScoringRequest request, policy.Tokenise(decision));

  // Token positions of the prompt's words: the description's words are the words of the prompt
  // that fall in its byte span. Special tokens (BOS) precede the plain encoding.
  const std::string prompt =
      agent::BuildPrompt(decision.goal, decision.description, decision.past_actions);
  const agent::TextSpan span = agent::DescriptionSpan(decision.goal, decision.description);
  const std::vector<int32_t> plain = policy.tokenizer().Encode(prompt, false);
  const int lead = static_cast<int>(request.prompt.size()) - static_cast<int>(plain.size());
  if (lead < 0 || !std::equal(plain.begin(), plain.end(), request.prompt.begin() + lead)) {
    return absl::InternalError(
        "the prompt's encoding is not [specials ; plain encoding]; cannot place the description");
  }
  DescriptionFunction fn;
  std::vector<ByteSpan> in_prompt;
  for (const ByteSpan& w : SplitWords(decision.description)) {
    fn.word_spans.push_back(w);
    in_prompt.push_back({span.begin + w.begin, span.begin + w.end});
  }
  VIPER_ASSIGN_OR_RETURN(std::vector<TokenRange> ranges,
                         TokenRangesOf(policy.tokenizer(), prompt, in_prompt));
  if (ranges.empty() || ranges.back().end <= ranges.front().begin) {
    return absl::InvalidArgumentError("the description has no tokens of its own");
  }
  const int64_t d_begin = lead + ranges.front().begin, d_end = lead + ranges.back().end;
  const int first = ranges.front().begin;
  for (TokenRange r : ranges) fn.word_tokens.push_back({r.begin - first, r.end - first});

  torch::NoGradGuard no_grad;
  std::vector<int64_t> ids(request.prompt.begin(), request.prompt.end());
  const torch::Tensor all = policy.model()
                                .Embed(torch::tensor(ids, torch::kInt64))
                                .to(torch::kFloat32)
                                .detach();  // [L, H]
  const int64_t L = all.size(0);
  fn.embeddings = all.slice(0, d_begin, d_end).clone();
  const torch::Tensor prefix = all.slice(0, 0, d_begin), suffix = all.slice(0, d_end, L);
  const torch::ScalarType model_dtype =
      policy.model().Embed(torch::zeros({1}, torch::kInt64)).scalar_type();
  const agent::Policy* p = &policy;
  fn.log_prob = [p, prefix, suffix, request, chosen,
                 model_dtype](const torch::Tensor& desc) -> torch::Tensor {
    const int64_t S = desc.size(0);
    torch::Tensor full = torch::cat({prefix.unsqueeze(0).expand({S, -1, -1}), desc,
                                     suffix.unsqueeze(0).expand({S, -1, -1})},
                                    1)
                             .to(model_dtype);
    std::vector<models::ScoringRequest> batch(S, request);
    auto out = p->scorer().ScoreEmbedded(full, batch);
    if (!out.ok()) return torch::Tensor();  // shape errors surface as "one value per row" errors
    return out->log_probs.select(1, chosen).to(torch::kFloat32);
  };
  auto scored = policy.Score({decision});
  if (!scored.ok()) return scored.status();
  const torch::Tensor probs = scored->log_probs[0].exp();
  for (size_t k = 0; k < decision.candidates.size(); ++k) {
    fn.candidates.push_back({decision.candidates[k], probs[k].item<double>()});
  }
  return fn;
}

absl::StatusOr<ActionAttribution> AttributeActionToWords(const agent::Policy& policy,
                                                         const agent::Decision& decision,
                                                         int chosen,
                                                         const models::IgOptions& options) {
  VIPER_ASSIGN_OR_RETURN(DescriptionFunction fn, MakeDescriptionFunction(policy, decision, chosen));
  ActionAttribution out;
  out.candidates = fn.candidates;
  VIPER_ASSIGN_OR_RETURN(out.ig,
                         models::IntegratedGradients(fn.log_prob, fn.embeddings,
                                                     torch::zeros_like(fn.embeddings), options));
  const torch::Tensor per_token = out.ig.attribution.sum(1).to(torch::kFloat64).contiguous();
  out.token_scores.assign(per_token.data_ptr<double>(),
                          per_token.data_ptr<double>() + per_token.numel());
  for (size_t w = 0; w < fn.word_spans.size(); ++w) {
    WordAttribution a;
    a.begin = fn.word_spans[w].begin;
    a.end = fn.word_spans[w].end;
    a.word = decision.description.substr(a.begin, a.end - a.begin);
    for (int t = fn.word_tokens[w].begin; t < fn.word_tokens[w].end; ++t)
      a.score += out.token_scores[t];
    out.words.push_back(std::move(a));
  }
  return out;
}

}  // namespace viper::explain
