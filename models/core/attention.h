// Attention kernels for the decoder: plain masked attention over one sequence (with its cache),
// and shared-prefix attention, where many short continuations attend to one prompt's keys and
// values without copying them (the scorer's trick: prompt once, K candidates against its cache).
#pragma once

#include <torch/torch.h>

namespace viper::models {

// q: [B, H, T, D]; k, v: [B, H, S, D]; allowed: bool [B, 1 or H, T, S] (true = attend).
torch::Tensor MaskedAttention(const torch::Tensor& q, const torch::Tensor& k, const torch::Tensor& v,
                              const torch::Tensor& allowed);

// Continuations of B prompts, each with C (padded) candidate rows of M tokens.
// q, k_self, v_self: [B, H, C, M, D] (the continuation tokens' own projections);
// k_prefix, v_prefix: [B, H, P, D] (each prompt's cached keys/values, shared by its C rows);
// prefix_allowed: bool [B, 1, C*M or 1, P]; self_allowed: bool [B, 1, C, M, M].
// Returns [B, H, C, M, D] — exactly softmax over [prefix keys ; own keys] of the joint scores.
torch::Tensor PrefixAttention(const torch::Tensor& q, const torch::Tensor& k_self, const torch::Tensor& v_self,
                              const torch::Tensor& k_prefix, const torch::Tensor& v_prefix,
                              const torch::Tensor& prefix_allowed, const torch::Tensor& self_allowed);

// Repeats K/V heads for grouped-query attention: [B, KVH, ...] -> [B, KVH * groups, ...].
torch::Tensor RepeatKvHeads(const torch::Tensor& x, int64_t groups);

}  // namespace viper::models
