// The policy's trainable tensors (LoRA + value head) as a versioned protocol::WeightSet of raw
// little-endian bytes, for the learner's broadcast and the actors' swap.
#pragma once

#include "absl/status/statusor.h"
#include "agent/policy.h"
#include "protocol/episode.h"

namespace viper::agent {

protocol::WeightSet ExportWeights(const Policy& policy, int64_t version);
// All-or-nothing: a set with an unknown name, wrong shape or dtype changes nothing.
absl::Status ApplyWeights(Policy* policy, const protocol::WeightSet& weights);

}  // namespace viper::agent
