#include "models/attribution/integrated_gradients.h"

#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"

namespace viper::models {

namespace {

constexpr double kPi = 3.14159265358979323846;

// P_n(t) and P_{n-1}(t) by the three-term recurrence (n >= 1).
std::pair<double, double> Legendre(int n, double t) {
  double prev = 1, cur = t;
  for (int k = 2; k <= n; ++k) {
    const double next = ((2 * k - 1) * t * cur - (k - 1) * prev) / k;
    prev = cur;
    cur = next;
  }
  return {cur, prev};
}

// Roots (descending) and weights of the n-point Gauss-Legendre rule on [-1, 1].
QuadratureRule GaussLegendreOnMinusOneOne(int n) {
  QuadratureRule rule;
  for (int i = 0; i < n; ++i) {
    double t = std::cos(kPi * (i + 0.75) / (n + 0.5));  // Tricomi's initial guess
    for (int iter = 0; iter < 100; ++iter) {
      const auto [pn, pn1] = Legendre(n, t);
      const double step = pn / (n * (t * pn - pn1) / (t * t - 1));
      t -= step;
      if (std::abs(step) < 1e-16) break;
    }
    const auto [pn, pn1] = Legendre(n, t);
    const double dp = n * (t * pn - pn1) / (t * t - 1);
    rule.alphas.push_back(t);
    rule.weights.push_back(2 / ((1 - t * t) * dp * dp));
  }
  return rule;
}

}  // namespace

const char* IgMethodName(IgMethod method) {
  switch (method) {
    case IgMethod::kGaussLegendre:
      return "gausslegendre";
    case IgMethod::kRiemannLeft:
      return "riemann_left";
    case IgMethod::kRiemannRight:
      return "riemann_right";
    case IgMethod::kRiemannMiddle:
      return "riemann_middle";
    case IgMethod::kRiemannTrapezoid:
      return "riemann_trapezoid";
  }
  return "?";
}

absl::StatusOr<IgMethod> ParseIgMethod(absl::string_view name) {
  for (IgMethod m : {IgMethod::kGaussLegendre, IgMethod::kRiemannLeft, IgMethod::kRiemannRight,
                     IgMethod::kRiemannMiddle, IgMethod::kRiemannTrapezoid}) {
    if (name == IgMethodName(m)) return m;
  }
  return absl::InvalidArgumentError(absl::StrCat("unknown integrated-gradients method \"", name,
                                                 "\" (gausslegendre, riemann_left, riemann_right, "
                                                 "riemann_middle, riemann_trapezoid)"));
}

absl::StatusOr<QuadratureRule> IgQuadrature(IgMethod method, int n) {
  if (n < 1) return absl::InvalidArgumentError(absl::StrCat("n_steps must be >= 1, got ", n));
  if (method == IgMethod::kRiemannTrapezoid && n < 2) {
    return absl::InvalidArgumentError("the trapezoid rule needs n_steps >= 2");
  }
  QuadratureRule rule;
  switch (method) {
    case IgMethod::kGaussLegendre: {
      rule = GaussLegendreOnMinusOneOne(n);
      // Ascending alphas, mapped to [0, 1].
      std::vector<double> a(n), w(n);
      for (int i = 0; i < n; ++i) {
        a[n - 1 - i] = 0.5 * (1 + rule.alphas[i]);
        w[n - 1 - i] = 0.5 * rule.weights[i];
      }
      rule.alphas = std::move(a);
      rule.weights = std::move(w);
      break;
    }
    case IgMethod::kRiemannLeft:
    case IgMethod::kRiemannRight:
    case IgMethod::kRiemannMiddle:
      for (int k = 0; k < n; ++k) {
        const double offset = method == IgMethod::kRiemannLeft    ? 0
                              : method == IgMethod::kRiemannRight ? 1
                                                                  : 0.5;
        rule.alphas.push_back((k + offset) / n);
        rule.weights.push_back(1.0 / n);
      }
      break;
    case IgMethod::kRiemannTrapezoid:
      for (int k = 0; k < n; ++k) {
        rule.alphas.push_back(static_cast<double>(k) / (n - 1));
        rule.weights.push_back((k == 0 || k == n - 1 ? 0.5 : 1.0) / (n - 1));
      }
      break;
  }
  return rule;
}

double IgResult::relative_gap() const {
  const double d = std::abs(delta());
  if (d == 0) return completeness_gap == 0 ? 0 : std::numeric_limits<double>::infinity();
  return std::abs(completeness_gap) / d;
}

namespace {

absl::Status CheckOutput(const torch::Tensor& out, int64_t rows) {
  if (!out.defined() || out.dim() != 1 || out.size(0) != rows) {
    return absl::InvalidArgumentError(
        absl::StrCat("the attributed function must return one value per row (", rows,
                     "), got shape ", out.defined() ? c10::str(out.sizes()) : "undefined"));
  }
  if (!torch::isfinite(out).all().item<bool>()) {
    return absl::InvalidArgumentError("the attributed function returned a non-finite value");
  }
  return absl::OkStatus();
}

absl::StatusOr<double> EvaluateOne(const BatchedScalarFunction& f, const torch::Tensor& x) {
  torch::NoGradGuard no_grad;
  torch::Tensor out = f(x.unsqueeze(0));
  if (absl::Status s = CheckOutput(out, 1); !s.ok()) return s;
  return out.to(torch::kFloat64).item<double>();
}

}  // namespace

absl::StatusOr<IgResult> IntegratedGradients(const BatchedScalarFunction& f,
                                             const torch::Tensor& input,
                                             const torch::Tensor& baseline,
                                             const IgOptions& options) {
  if (!input.defined() || input.numel() == 0)
    return absl::InvalidArgumentError("integrated gradients: empty input");
  if (!torch::isFloatingType(input.scalar_type())) {
    return absl::InvalidArgumentError(
        "integrated gradients: the input must be a floating-point tensor");
  }
  if (!baseline.defined() || baseline.sizes() != input.sizes()) {
    return absl::InvalidArgumentError(
        absl::StrCat("integrated gradients: baseline shape ",
                     baseline.defined() ? c10::str(baseline.sizes()) : "undefined",
                     " differs from the input's ", c10::str(input.sizes())));
  }
  auto rule = IgQuadrature(options.method, options.n_steps);
  if (!rule.ok()) return rule.status();
  const torch::Tensor x = input.detach();
  const torch::Tensor x0 = baseline.detach().to(x.scalar_type());
  const torch::Tensor diff = x - x0;
  const int64_t n = options.n_steps;
  const int64_t chunk = options.internal_batch_size > 0 ? options.internal_batch_size : n;

  torch::Tensor grad_sum = torch::zeros_like(x, x.options().dtype(torch::kFloat64));
  for (int64_t start = 0; start < n; start += chunk) {
    const int64_t len = std::min(chunk, n - start);
    std::vector<double> a(rule->alphas.begin() + start, rule->alphas.begin() + start + len);
    std::vector<double> w(rule->weights.begin() + start, rule->weights.begin() + start + len);
    std::vector<int64_t> shape = {len};
    for (int64_t d = 0; d < x.dim(); ++d) shape.push_back(1);
    auto alphas = torch::tensor(a, torch::kFloat64).to(x.device()).to(x.scalar_type()).view(shape);
    auto weights = torch::tensor(w, torch::kFloat64).to(x.device()).view(shape);
    torch::Tensor scaled =
        (x0.unsqueeze(0) + alphas * diff.unsqueeze(0)).detach().requires_grad_(true);
    torch::Tensor out = f(scaled);
    if (absl::Status s = CheckOutput(out.detach(), len); !s.ok()) return s;
    if (!out.requires_grad()) {
      return absl::InvalidArgumentError(
          "integrated gradients: the function's output does not depend on its input");
    }
    torch::Tensor grads =
        torch::autograd::grad({out.sum()}, {scaled}, /*grad_outputs=*/{}, /*retain_graph=*/false,
                              /*create_graph=*/false, /*allow_unused=*/true)[0];
    if (!grads.defined()) grads = torch::zeros_like(scaled);
    grad_sum += (grads.to(torch::kFloat64) * weights).sum(0);
  }
  IgResult result;
  result.attribution = (diff.to(torch::kFloat64) * grad_sum).to(torch::kFloat32);
  auto fx = EvaluateOne(f, x);
  if (!fx.ok()) return fx.status();
  auto fx0 = EvaluateOne(f, x0);
  if (!fx0.ok()) return fx0.status();
  result.f_input = *fx;
  result.f_baseline = *fx0;
  result.completeness_gap =
      (diff.to(torch::kFloat64) * grad_sum).sum().item<double>() - result.delta();
  return result;
}

absl::StatusOr<torch::Tensor> InputGradient(const BatchedScalarFunction& f,
                                            const torch::Tensor& input) {
  if (!input.defined() || input.numel() == 0)
    return absl::InvalidArgumentError("input gradient: empty input");
  torch::Tensor x = input.detach().unsqueeze(0).clone().requires_grad_(true);
  torch::Tensor out = f(x);
  if (absl::Status s = CheckOutput(out.detach(), 1); !s.ok()) return s;
  if (!out.requires_grad())
    return absl::InvalidArgumentError("input gradient: the output does not depend on the input");
  torch::Tensor g = torch::autograd::grad({out.sum()}, {x}, {}, false, false, true)[0];
  if (!g.defined()) g = torch::zeros_like(x);
  return g.squeeze(0).to(torch::kFloat32);
}

}  // namespace viper::models
