#include "learner/bc_trainer.h"

#include <gtest/gtest.h>

namespace viper::learner {
namespace {

TEST(BcLearningRateTest, ConstantIsTheConfiguredRate) {
  BcOptions o;
  o.learning_rate = 3e-3;
  o.lr_schedule = "constant";
  EXPECT_DOUBLE_EQ(BcLearningRate(o, 0, 1000), 3e-3);
  EXPECT_DOUBLE_EQ(BcLearningRate(o, 999, 1000), 3e-3);
}

TEST(BcLearningRateTest, CosineIsTheDefaultAndWarmsUpThenDecaysToZero) {
  BcOptions o;
  EXPECT_EQ(o.lr_schedule, "cosine");
  o.learning_rate = 2e-3;
  const int64_t total = 1000;
  EXPECT_NEAR(BcLearningRate(o, 0, total), 2e-3 / 50, 1e-9);  // first warm-up step
  EXPECT_NEAR(BcLearningRate(o, 49, total), 2e-3 * 0.5 * (1 + std::cos(M_PI * 0.049)), 1e-9);
  EXPECT_NEAR(BcLearningRate(o, 500, total), 1e-3, 1e-9);  // half way down
  EXPECT_LT(BcLearningRate(o, 999, total), 1e-8);
  EXPECT_GT(BcLearningRate(o, 200, total), BcLearningRate(o, 800, total));
}

TEST(BcLearningRateTest, UnknownScheduleIsRefusedBeforeTraining) {
  BcOptions o;
  o.lr_schedule = "linear";
  Demonstrations demos;
  auto r = TrainBehaviourCloning(/*policy=*/nullptr, demos, o);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(r.status().message().find("linear"), std::string::npos) << r.status();
}

}  // namespace
}  // namespace viper::learner
