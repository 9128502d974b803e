#include "models/attribution/integrated_gradients.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>

namespace viper::models {
namespace {

TEST(IgQuadratureTest, TwoPointGaussLegendreIsTheTextbookRule) {
  auto rule = IgQuadrature(IgMethod::kGaussLegendre, 2);
  ASSERT_TRUE(rule.ok());
  const double h = 0.5 / std::sqrt(3.0);
  EXPECT_NEAR(rule->alphas[0], 0.5 - h, 1e-14);
  EXPECT_NEAR(rule->alphas[1], 0.5 + h, 1e-14);
  EXPECT_NEAR(rule->weights[0], 0.5, 1e-14);
  EXPECT_NEAR(rule->weights[1], 0.5, 1e-14);
}

TEST(IgQuadratureTest, GaussLegendreIsExactUpToDegreeTwoNMinusOne) {
  for (int n : {1, 3, 5, 50}) {
    auto rule = IgQuadrature(IgMethod::kGaussLegendre, n);
    ASSERT_TRUE(rule.ok());
    double sum_w = 0;
    for (double w : rule->weights) sum_w += w;
    EXPECT_NEAR(sum_w, 1.0, 1e-13) << n;
    for (int degree = 0; degree <= 2 * n - 1; degree += std::max(1, n / 3)) {
      double integral = 0;
      for (int k = 0; k < n; ++k) integral += rule->weights[k] * std::pow(rule->alphas[k], degree);
      EXPECT_NEAR(integral, 1.0 / (degree + 1), 1e-12) << "n " << n << " degree " << degree;
    }
    for (int k = 1; k < n; ++k) EXPECT_LT(rule->alphas[k - 1], rule->alphas[k]);
  }
}

TEST(IgQuadratureTest, RiemannRulesFollowCaptum) {
  auto left = IgQuadrature(IgMethod::kRiemannLeft, 4);
  auto right = IgQuadrature(IgMethod::kRiemannRight, 4);
  auto middle = IgQuadrature(IgMethod::kRiemannMiddle, 4);
  auto trap = IgQuadrature(IgMethod::kRiemannTrapezoid, 5);
  ASSERT_TRUE(left.ok() && right.ok() && middle.ok() && trap.ok());
  EXPECT_THAT(left->alphas, ::testing::ElementsAre(0, 0.25, 0.5, 0.75));
  EXPECT_THAT(right->alphas, ::testing::ElementsAre(0.25, 0.5, 0.75, 1));
  EXPECT_THAT(middle->alphas, ::testing::ElementsAre(0.125, 0.375, 0.625, 0.875));
  EXPECT_THAT(left->weights, ::testing::Each(0.25));
  EXPECT_THAT(trap->alphas, ::testing::ElementsAre(0, 0.25, 0.5, 0.75, 1));
  EXPECT_THAT(trap->weights, ::testing::ElementsAre(0.125, 0.25, 0.25, 0.25, 0.125));
}

TEST(IgQuadratureTest, RejectsTooFewSteps) {
  EXPECT_FALSE(IgQuadrature(IgMethod::kGaussLegendre, 0).ok());
  EXPECT_FALSE(IgQuadrature(IgMethod::kRiemannTrapezoid, 1).ok());
  EXPECT_TRUE(ParseIgMethod("riemann_middle").ok());
  auto bad = ParseIgMethod("simpson");
  ASSERT_FALSE(bad.ok());
  EXPECT_THAT(std::string(bad.status().message()), ::testing::HasSubstr("simpson"));
}

// F(x) = sum_i c_i x_i^2 per row: with a zero baseline IG is exactly c_i x_i^2.
torch::Tensor Quadratic(const torch::Tensor& batch) {
  const torch::Tensor c = torch::arange(1, batch.size(1) + 1, torch::kFloat32);
  return (batch.pow(2) * c).sum(1);
}

TEST(IntegratedGradientsTest, QuadraticIsExactWithGaussLegendre) {
  const torch::Tensor x = torch::tensor({0.5f, -1.0f, 2.0f});
  auto r = IntegratedGradients(Quadratic, x, torch::zeros_like(x), {.n_steps = 4});
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_NEAR(r->attribution[0].item<float>(), 0.25, 1e-5);
  EXPECT_NEAR(r->attribution[1].item<float>(), 2.0, 1e-5);
  EXPECT_NEAR(r->attribution[2].item<float>(), 12.0, 1e-5);
  EXPECT_NEAR(r->f_input, 14.25, 1e-5);
  EXPECT_NEAR(r->f_baseline, 0.0, 1e-12);
  EXPECT_LT(std::abs(r->completeness_gap), 1e-4);
}

TEST(IntegratedGradientsTest, LeftRiemannHasTheKnownBias) {
  // d/dx x^2 = 2x; left Riemann with n steps gives 2 x^2 * (n-1)/(2n) = x^2 (1 - 1/n).
  const torch::Tensor x = torch::tensor({2.0f});
  auto r = IntegratedGradients(Quadratic, x, torch::zeros_like(x),
                               {.n_steps = 10, .method = IgMethod::kRiemannLeft});
  ASSERT_TRUE(r.ok());
  EXPECT_NEAR(r->attribution[0].item<float>(), 4.0 * 0.9, 1e-5);
  EXPECT_NEAR(r->completeness_gap, -0.4, 1e-5);
}

TEST(IntegratedGradientsTest, SmoothNonlinearFunctionHasNegligibleGap) {
  auto f = [](const torch::Tensor& b) { return torch::sin(3 * b).sum(1) * torch::tanh(b.sum(1)); };
  const torch::Tensor x = torch::tensor({0.3f, -0.7f, 1.1f, 0.2f});
  auto r = IntegratedGradients(f, x, torch::zeros_like(x), {.n_steps = 50});
  ASSERT_TRUE(r.ok());
  EXPECT_GT(std::abs(r->delta()), 0.1);
  EXPECT_LT(r->relative_gap(), 1e-4);
}

TEST(IntegratedGradientsTest, InternalBatchingGivesTheSameAttribution) {
  auto f = [](const torch::Tensor& b) { return torch::exp(b.view({b.size(0), -1})).sum(1); };
  const torch::Tensor x = torch::rand({3, 4});
  const torch::Tensor base = torch::full({3, 4}, -0.5f);
  auto all = IntegratedGradients(f, x, base, {.n_steps = 20});
  auto chunked = IntegratedGradients(f, x, base, {.n_steps = 20, .internal_batch_size = 6});
  ASSERT_TRUE(all.ok() && chunked.ok());
  EXPECT_LT((all->attribution - chunked->attribution).abs().max().item<float>(), 1e-6);
  EXPECT_EQ(all->attribution.sizes(), x.sizes());
}

TEST(IntegratedGradientsTest, RanksTheOnlyInputTheOutputDependsOn) {
  // Output depends on element 3 only; others get exactly zero.
  auto f = [](const torch::Tensor& b) { return torch::tanh(b.select(1, 3)) * 2; };
  const torch::Tensor x = torch::tensor({5.0f, -4.0f, 3.0f, 0.5f, 2.0f});
  auto r = IntegratedGradients(f, x, torch::zeros_like(x));
  ASSERT_TRUE(r.ok());
  EXPECT_EQ(r->attribution.abs().argmax().item<int64_t>(), 3);
  EXPECT_EQ(r->attribution.abs().sum().item<float>(), r->attribution.abs()[3].item<float>());
}

TEST(IntegratedGradientsTest, BadInputsAreErrors) {
  const torch::Tensor x = torch::ones({3});
  EXPECT_FALSE(IntegratedGradients(Quadratic, x, torch::zeros({4})).ok());
  EXPECT_FALSE(IntegratedGradients(Quadratic, torch::ones({3}, torch::kInt64),
                                   torch::zeros({3}, torch::kInt64))
                   .ok());
  EXPECT_FALSE(IntegratedGradients(Quadratic, torch::Tensor(), torch::Tensor()).ok());
  auto wrong_rows = [](const torch::Tensor& b) { return b.sum(); };
  auto r = IntegratedGradients(wrong_rows, x, torch::zeros_like(x));
  ASSERT_FALSE(r.ok());
  EXPECT_THAT(std::string(r.status().message()), ::testing::HasSubstr("one value per row"));
  auto non_finite = [](const torch::Tensor& b) { return torch::log(b.sum(1) - 10); };
  EXPECT_FALSE(IntegratedGradients(non_finite, x, torch::zeros_like(x)).ok());
  auto constant = [](const torch::Tensor& b) { return torch::ones({b.size(0)}); };
  EXPECT_FALSE(IntegratedGradients(constant, x, torch::zeros_like(x)).ok());
}

TEST(InputGradientTest, IsTheAnalyticGradient) {
  const torch::Tensor x = torch::tensor({1.0f, 2.0f});
  auto g = InputGradient(Quadratic, x);
  ASSERT_TRUE(g.ok());
  EXPECT_NEAR((*g)[0].item<float>(), 2.0, 1e-6);
  EXPECT_NEAR((*g)[1].item<float>(), 8.0, 1e-6);
}

}  // namespace
}  // namespace viper::models
