// The policy's trainable tensors (LoRA + value head) as a versioned rl::WeightSet of raw
// little-endian bytes, for the learner's broadcast and the actors' swap.
#pragma once

#include "absl/status/statusor.h"
#include "agent/policy.h"
#include "learner/episode.h"

namespace viper::agent {

rl::WeightSet ExportWeights(const Policy& policy, int64_t version);
// All-or-nothing: a set with an unknown name, wrong shape or dtype changes nothing.
absl::Status ApplyWeights(Policy* policy, const rl::WeightSet& weights);

}  // namespace viper::agent
