#include "models/core/flat_parameters.h"

#include <gtest/gtest.h>

namespace viper::models {
namespace {

torch::nn::Sequential TwoLayers() {
  torch::manual_seed(7);
  return torch::nn::Sequential(torch::nn::Linear(3, 4), torch::nn::Functional(torch::tanh), torch::nn::Linear(4, 2));
}

TEST(FlatParametersTest, ParametersBecomeViewsOfTheBufferWithTheirValues) {
  auto net = TwoLayers();
  std::vector<torch::Tensor> before;
  for (const auto& p : net->parameters()) before.push_back(p.detach().clone());
  FlatParameters flat(net->parameters());
  ASSERT_EQ(flat.numel(), 3 * 4 + 4 + 4 * 2 + 2);
  for (size_t i = 0; i < before.size(); ++i) EXPECT_TRUE(torch::equal(net->parameters()[i], before[i])) << i;
  // The module's own tensors read the buffer: a change to the buffer shows in its output.
  const auto x = torch::randn({5, 3});
  const auto y = net->forward(x).detach().clone();
  {
    torch::NoGradGuard no_grad;
    flat.buffer().mul_(0.5);
  }
  EXPECT_FALSE(torch::allclose(net->forward(x), y));
  EXPECT_TRUE(net->parameters()[0].is_leaf());
  EXPECT_TRUE(net->parameters()[0].requires_grad());
}

// AdamW is elementwise and clip_grad_norm_ uses the global norm, so the buffer takes exactly the
// per-tensor steps.
TEST(FlatParametersTest, AdamWOnTheBufferTakesThePerTensorSteps) {
  auto reference = TwoLayers();
  auto flat_net = TwoLayers();
  FlatParameters flat(flat_net->parameters());
  torch::optim::AdamW per_tensor(reference->parameters(), torch::optim::AdamWOptions(0.05).weight_decay(0.01));
  torch::optim::AdamW on_buffer(std::vector<torch::Tensor>{flat.buffer()},
                                torch::optim::AdamWOptions(0.05).weight_decay(0.01));
  torch::manual_seed(3);
  const auto x = torch::randn({8, 3}), target = torch::randn({8, 2});
  for (int step = 0; step < 4; ++step) {
    per_tensor.zero_grad();
    torch::mse_loss(reference->forward(x), target).backward();
    torch::nn::utils::clip_grad_norm_(reference->parameters(), 0.1);
    per_tensor.step();

    auto grads = torch::autograd::grad({torch::mse_loss(flat_net->forward(x), target)}, flat.params());
    torch::Tensor flat_grad = torch::empty({flat.numel()});
    flat.FlattenInto(grads, flat_grad);
    flat.buffer().mutable_grad() = flat_grad;
    torch::nn::utils::clip_grad_norm_(std::vector<torch::Tensor>{flat.buffer()}, 0.1);
    on_buffer.step();
  }
  const auto ref_params = reference->parameters(), flat_params = flat_net->parameters();
  for (size_t i = 0; i < ref_params.size(); ++i) {
    EXPECT_FALSE(torch::equal(ref_params[i], TwoLayers()->parameters()[i])) << "parameter " << i << " never moved";
    EXPECT_TRUE(torch::allclose(flat_params[i], ref_params[i], 1e-6, 1e-7)) << "parameter " << i;
  }
}

TEST(FlatParametersTest, TiedTensorGetsOneSliceAndUnusedGradientsAreZero) {
  auto w = torch::randn({2, 3}, torch::requires_grad());
  auto b = torch::randn({4}, torch::requires_grad());
  FlatParameters flat({w, b, w});
  ASSERT_EQ(flat.params().size(), 2u);
  EXPECT_EQ(flat.numel(), 10);
  torch::Tensor g = torch::empty({10});
  flat.FlattenInto({torch::ones({2, 3}), torch::Tensor()}, g);
  EXPECT_TRUE(torch::equal(g, torch::cat({torch::ones({6}), torch::zeros({4})})));
  torch::Tensor reused = torch::full({10}, 7.0);
  flat.FlattenInto({torch::Tensor(), torch::full({4}, 2.0)}, reused);
  EXPECT_TRUE(torch::equal(reused, torch::cat({torch::zeros({6}), torch::full({4}, 2.0)})));
  torch::Tensor short_out = torch::empty({9});
  EXPECT_THROW(flat.FlattenInto({torch::Tensor(), torch::Tensor()}, short_out), c10::Error);
  EXPECT_THROW(flat.FlattenInto({torch::ones({6})}, g), c10::Error);
  EXPECT_THROW(flat.FlattenInto({torch::ones({5}), torch::ones({4})}, g), c10::Error);
}

TEST(FlatParametersTest, RejectsOtherDtypes) {
  auto h = torch::randn({3}, torch::kFloat64).set_requires_grad(true);
  EXPECT_THROW(FlatParameters({h}), c10::Error);
}

}  // namespace
}  // namespace viper::models
