// Layer norm over the last dimension, computed in the weights' dtype. Under CPU autocast a matmul
// hands it bfloat16 activations while the weights stay float32, and libtorch 1.13's layer_norm
// requires the two to match.
#pragma once

#include <torch/torch.h>

namespace viper::models {

inline torch::Tensor LayerNormLastDim(const torch::Tensor& x, const torch::Tensor& weight, const torch::Tensor& bias,
                                      double eps) {
  return torch::layer_norm(x.to(weight.scalar_type()), {x.size(-1)}, weight, bias, eps);
}

}  // namespace viper::models
