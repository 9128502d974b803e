// Integrated gradients (Sundararajan et al. 2017) with Captum's semantics: the path integral of
// dF/dx from a baseline x' to the input x, approximated by a quadrature rule over alpha in [0, 1],
//   attr = (x - x') * sum_k w_k dF(x' + alpha_k (x - x'))/dx,
// and the completeness gap sum(attr) - (F(x) - F(x')) reported with every attribution (Captum's
// "convergence delta"). The function is any differentiable scalar-per-row torch computation, so
// the same engine serves action -> word embeddings (policy) and concept -> pixels (captioner).
#pragma once

#include <torch/torch.h>

#include <functional>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace viper::models {

// Captum's approximation methods.
enum class IgMethod {
  kGaussLegendre,
  kRiemannLeft,
  kRiemannRight,
  kRiemannMiddle,
  kRiemannTrapezoid
};
const char* IgMethodName(IgMethod method);  // "gausslegendre", "riemann_left", ...
absl::StatusOr<IgMethod> ParseIgMethod(absl::string_view name);

struct IgOptions {
  int n_steps = 50;
  IgMethod method = IgMethod::kGaussLegendre;
  // Scaled inputs evaluated per forward/backward pass (Captum's internal_batch_size); 0 = all.
  int internal_batch_size = 0;
};

// Quadrature nodes alpha_k in [0, 1] and weights w_k (summing to 1) of `method` with n points.
// Gauss-Legendre: alpha = (1 + t) / 2, w = omega / 2 for the roots t and weights omega on [-1, 1],
// computed by Newton's method on the Legendre recurrence (no tables).
struct QuadratureRule {
  std::vector<double> alphas;
  std::vector<double> weights;
};
absl::StatusOr<QuadratureRule> IgQuadrature(IgMethod method, int n_steps);

// Maps a batch of inputs [S, ...] (the input's shape with a leading batch dimension) to one value
// per row [S]. Must be differentiable with respect to its argument.
using BatchedScalarFunction = std::function<torch::Tensor(const torch::Tensor&)>;

struct IgResult {
  torch::Tensor attribution;  // the input's shape, float32
  double f_input = 0;         // F(x)
  double f_baseline = 0;      // F(x')
  double delta() const { return f_input - f_baseline; }
  double completeness_gap = 0;  // sum(attribution) - delta()
  // |gap| / |delta| (0 when both are 0; infinity when only delta is 0).
  double relative_gap() const;
};

// Errors (InvalidArgument): undefined or empty input, baseline shape differing from the input,
// non-floating input, n_steps < 1 (< 2 for the trapezoid rule), a function that does not return
// one finite value per row.
absl::StatusOr<IgResult> IntegratedGradients(const BatchedScalarFunction& f,
                                             const torch::Tensor& input,
                                             const torch::Tensor& baseline,
                                             const IgOptions& options = {});

// dF/dx at x itself (one row), for the plain-gradient saliency baseline.
absl::StatusOr<torch::Tensor> InputGradient(const BatchedScalarFunction& f,
                                            const torch::Tensor& input);

}  // namespace viper::models
