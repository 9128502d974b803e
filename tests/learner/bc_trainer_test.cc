#include "learner/bc_trainer.h"

#include <gtest/gtest.h>

#include <cmath>
#include <functional>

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

TEST(BcOptionsTest, EachBadFieldIsNamed) {
  EXPECT_TRUE(ValidateBcOptions(BcOptions()).ok());
  const std::vector<std::pair<std::function<void(BcOptions*)>, std::string>> cases = {
      {[](BcOptions* o) { o->epochs = 0; }, "epoch"},
      {[](BcOptions* o) { o->batch_size = 0; }, "batch size"},
      {[](BcOptions* o) { o->learning_rate = 0; }, "learning rate"},
      {[](BcOptions* o) { o->learning_rate = std::nan(""); }, "learning rate"},
      {[](BcOptions* o) { o->length_group_batches = -1; }, "length grouping"},
      {[](BcOptions* o) { o->minutes = -1; }, "minutes"},
      {[](BcOptions* o) { o->lm_weight = INFINITY; }, "LM weight"},
      {[](BcOptions* o) { o->eval_games = -2; }, "eval games"},
  };
  for (const auto& [mutate, named] : cases) {
    BcOptions o;
    mutate(&o);
    const auto s = ValidateBcOptions(o);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << named;
    EXPECT_NE(s.message().find(named), std::string::npos) << s;
  }
}

// Decisions with 1..30 candidates of 2..5 words and prompts of varying length.
std::vector<protocol::StepRecord> MixedDecisions(int n) {
  Rng rng(7);
  std::vector<protocol::StepRecord> steps(n);
  for (auto& s : steps) {
    s.goal = "put a apple in fridge";
    s.description = std::string(rng.UniformInt(1, 40), 'x');
    const int k = rng.UniformInt(1, 30);
    for (int c = 0; c < k; ++c)
      s.candidates.push_back(c % 3 == 0 ? "go to cabinet 1" : "take apple 1 from countertop 2");
    if (rng.Bernoulli(0.5)) s.candidates.push_back("look");
  }
  return steps;
}

// Candidate slots the scorer pads each batch to: batch size x the largest candidate count.
size_t PaddedCandidates(const std::vector<protocol::StepRecord>& steps,
                        const std::vector<std::vector<size_t>>& batches) {
  size_t padded = 0;
  for (const auto& b : batches) {
    size_t k = 0;
    for (size_t i : b) k = std::max(k, steps[i].candidates.size());
    padded += k * b.size();
  }
  return padded;
}

TEST(EpochBatchesTest, EveryDecisionOnceAndLessPaddingWhenGrouped) {
  const auto steps = MixedDecisions(1000);
  Rng plain_rng(3), grouped_rng(3);
  const auto plain = EpochBatches(steps, 16, /*length_group_batches=*/0, &plain_rng);
  const auto grouped = EpochBatches(steps, 16, /*length_group_batches=*/8, &grouped_rng);
  for (const auto* batches : {&plain, &grouped}) {
    std::vector<int> seen(steps.size(), 0);
    for (const auto& b : *batches) {
      EXPECT_LE(b.size(), 16u);
      for (size_t i : b) ++seen[i];
    }
    EXPECT_EQ(std::count(seen.begin(), seen.end(), 1), static_cast<long>(steps.size()));
    EXPECT_EQ(batches->size(), 63u);  // ceil(1000 / 16)
  }
  EXPECT_LT(PaddedCandidates(steps, grouped), 0.8 * PaddedCandidates(steps, plain));
  // Grouping stays within windows of 8 batches: the epoch is still shuffled, not sorted whole.
  size_t ascending = 0;
  for (size_t i = 1; i < grouped.size(); ++i)
    ascending +=
        steps[grouped[i][0]].candidates.size() >= steps[grouped[i - 1][0]].candidates.size();
  EXPECT_LT(ascending, grouped.size() - 5);
}

TEST(EpochBatchesTest, EpochsDiffer) {
  const auto steps = MixedDecisions(200);
  Rng rng(5);
  EXPECT_NE(EpochBatches(steps, 16, 4, &rng), EpochBatches(steps, 16, 4, &rng));
}

}  // namespace
}  // namespace viper::learner
