#include "models/lm/value_head.h"

#include "gtest/gtest.h"
#include "test_models.h"

namespace viper::models {
namespace {

TEST(ValueHeadTest, AFreshCriticPredictsZeroButCanLearn) {
  ValueHead head(16, 8, /*seed=*/4);
  auto hidden = torch::randn({5, 16}) * 30;  // large hidden states, as a trained LM's are
  auto v = head->forward(hidden);
  ASSERT_EQ(v.sizes(), (std::vector<int64_t>{5}));
  EXPECT_EQ(v.abs().max().item<float>(), 0.0f);
  // The output layer still gets a gradient (its input is the non-zero hidden layer).
  (v - 1).pow(2).sum().backward();
  double grad = 0;
  for (const auto& p : head->named_parameters()) {
    if (p.key().rfind("out.", 0) == 0) grad += p.value().grad().abs().sum().item<double>();
  }
  EXPECT_GT(grad, 0.0);
}

TEST(ValueHeadTest, SavedHeadLoadsBackAndAWrongShapeIsNamed) {
  ValueHead a(16, 8, 4);
  {
    torch::NoGradGuard ng;
    for (auto& p : a->parameters()) p.copy_(torch::randn(p.sizes()));
  }
  const std::string path = testing::TempDir("value_head") + "/value_head.safetensors";
  ASSERT_TRUE(a->Save(path).ok());
  ValueHead b(16, 8, 9);
  ASSERT_TRUE(b->Load(path).ok());
  auto hidden = torch::randn({3, 16});
  EXPECT_TRUE(torch::equal(a->forward(hidden), b->forward(hidden)));
  ValueHead wider(16, 12, 4);
  const absl::Status s = wider->Load(path);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("value_head.fc1.weight"), std::string::npos) << s;
}

}  // namespace
}  // namespace viper::models
