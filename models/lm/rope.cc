#include "models/lm/rope.h"

#include <cmath>

namespace viper::models {

RotaryEmbedding::RotaryEmbedding(const LlamaConfig& config) {
  const int64_t dim = config.head_dim;
  // float32 exponent as transformers computes it, so our frequencies match its bit for bit.
  auto exponent = torch::arange(0, dim, 2, torch::kInt64).to(torch::kFloat32) / static_cast<float>(dim);
  torch::Tensor inv =
      (1.0 / torch::pow(torch::tensor(static_cast<float>(config.rope_theta)), exponent)).to(torch::kFloat64);
  if (config.rope_scaling.has_value()) {
    const RopeScaling& s = *config.rope_scaling;
    if (s.rope_type == "llama3") {
      // Wavelengths longer than original/low_freq_factor are divided by `factor`, shorter than
      // original/high_freq_factor are kept, and the band between is interpolated smoothly.
      const double low_wavelen = s.original_max_position_embeddings / s.low_freq_factor;
      const double high_wavelen = s.original_max_position_embeddings / s.high_freq_factor;
      auto acc = inv.accessor<double, 1>();
      for (int64_t i = 0; i < inv.size(0); ++i) {
        const double f = acc[i];
        const double wavelen = 2 * M_PI / f;
        double out = f;
        if (wavelen > low_wavelen) {
          out = f / s.factor;
        } else if (wavelen >= high_wavelen) {
          const double smooth = (s.original_max_position_embeddings / wavelen - s.low_freq_factor) /
                                (s.high_freq_factor - s.low_freq_factor);
          out = (1 - smooth) * f / s.factor + smooth * f;
        }
        acc[i] = out;
      }
    } else if (s.rope_type == "linear") {
      inv = inv / s.factor;
    }
  }
  inv_freq_ = inv.to(torch::kFloat32);
}

std::pair<torch::Tensor, torch::Tensor> RotaryEmbedding::CosSin(const torch::Tensor& positions) const {
  auto inv = inv_freq_.to(positions.device());
  // [B, T, 1] x [D/2] -> [B, T, D/2], then duplicated for the two halves.
  auto freqs = positions.to(torch::kFloat32).unsqueeze(-1) * inv;
  auto emb = torch::cat({freqs, freqs}, -1);
  return {emb.cos(), emb.sin()};
}

torch::Tensor ApplyRotary(const torch::Tensor& x, const torch::Tensor& cos, const torch::Tensor& sin) {
  const int64_t half = x.size(-1) / 2;
  auto x1 = x.narrow(-1, 0, half);
  auto x2 = x.narrow(-1, half, half);
  auto rotated = torch::cat({-x2, x1}, -1);
  auto c = cos.unsqueeze(1).to(x.scalar_type());
  auto s = sin.unsqueeze(1).to(x.scalar_type());
  return x * c + rotated * s;
}

}  // namespace viper::models
