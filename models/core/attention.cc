#include "models/core/attention.h"

#include <cmath>

namespace viper::models {
namespace {
// A large negative instead of -inf keeps rows that happen to be fully masked (padding) finite.
constexpr double kMaskValue = -1e30;
}  // namespace

torch::Tensor MaskedAttention(const torch::Tensor& q, const torch::Tensor& k, const torch::Tensor& v,
                              const torch::Tensor& allowed) {
  const double scale = 1.0 / std::sqrt(static_cast<double>(q.size(-1)));
  auto scores = torch::matmul(q, k.transpose(-2, -1)).to(torch::kFloat32) * scale;
  scores = scores.masked_fill(allowed.logical_not(), kMaskValue);
  auto probs = torch::softmax(scores, -1).to(q.scalar_type());
  return torch::matmul(probs, v);
}

torch::Tensor PrefixAttention(const torch::Tensor& q, const torch::Tensor& k_self, const torch::Tensor& v_self,
                              const torch::Tensor& k_prefix, const torch::Tensor& v_prefix,
                              const torch::Tensor& prefix_allowed, const torch::Tensor& self_allowed) {
  const int64_t B = q.size(0), H = q.size(1), C = q.size(2), M = q.size(3), D = q.size(4);
  const int64_t P = k_prefix.size(2);
  const double scale = 1.0 / std::sqrt(static_cast<double>(D));
  // Scores against the prompt: all C*M queries of a prompt in one matmul with its P keys.
  auto q_flat = q.reshape({B, H, C * M, D});
  auto s_prefix = torch::matmul(q_flat, k_prefix.transpose(-2, -1)).to(torch::kFloat32) * scale;  // [B,H,CM,P]
  s_prefix = s_prefix.masked_fill(prefix_allowed.logical_not(), kMaskValue);
  // Scores against the row's own tokens.
  auto s_self = torch::matmul(q, k_self.transpose(-2, -1)).to(torch::kFloat32) * scale;  // [B,H,C,M,M]
  s_self = s_self.masked_fill(self_allowed.logical_not(), kMaskValue).reshape({B, H, C * M, M});
  auto probs = torch::softmax(torch::cat({s_prefix, s_self}, -1), -1).to(q.scalar_type());
  auto p_prefix = probs.narrow(-1, 0, P);
  auto p_self = probs.narrow(-1, P, M).reshape({B, H, C, M, M});
  auto out = torch::matmul(p_prefix, v_prefix).reshape({B, H, C, M, D});
  return out + torch::matmul(p_self, v_self);
}

torch::Tensor RepeatKvHeads(const torch::Tensor& x, int64_t groups) {
  if (groups == 1) return x;
  return x.repeat_interleave(groups, 1);
}

}  // namespace viper::models
