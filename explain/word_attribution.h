// Action -> description words: integrated gradients of log pi(chosen | prompt) with respect to
// the input embeddings of the description's tokens (the rest of the prompt and the candidates
// fixed), summed over the embedding dimension and merged over each word's pieces.
#pragma once

#include <vector>

#include "absl/status/statusor.h"
#include "agent/policy.h"
#include "explain/localisation/explanation.h"
#include "explain/token_spans.h"
#include "models/attribution/integrated_gradients.h"

namespace viper::explain {

struct ActionAttribution {
  std::vector<WordAttribution> words;            // every word of the description, in order
  std::vector<CandidateProbability> candidates;  // pi over the admissible actions at the input
  std::vector<double> token_scores;              // per description token
  models::IgResult ig;                           // attribution [description tokens, hidden]
};

// Errors: `chosen` outside the candidates, an empty description, a decision the policy cannot
// score. Baseline: zero embeddings for the description tokens (METHOD.md).
absl::StatusOr<ActionAttribution> AttributeActionToWords(const agent::Policy& policy,
                                                         const agent::Decision& decision,
                                                         int chosen,
                                                         const models::IgOptions& options);

// The description embeddings [D, H] of `decision` and the function log pi(chosen) of a batch of
// them [S, D, H] -> [S]: the pieces AttributeActionToWords integrates, exposed for the baseline
// that scales each word's embedding by the captioner's confidence in it.
struct DescriptionFunction {
  torch::Tensor embeddings;                // [D, H]
  std::vector<TokenRange> word_tokens;     // per description word, into the D tokens
  std::vector<ByteSpan> word_spans;        // per description word, into the description
  models::BatchedScalarFunction log_prob;  // [S, D, H] -> [S]
  std::vector<CandidateProbability> candidates;
};
absl::StatusOr<DescriptionFunction> MakeDescriptionFunction(const agent::Policy& policy,
                                                            const agent::Decision& decision,
                                                            int chosen);

}  // namespace viper::explain
