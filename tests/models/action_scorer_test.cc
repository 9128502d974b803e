#include "models/lm/action_scorer.h"

#include "common/random.h"
#include "gtest/gtest.h"
#include "test_models.h"

namespace viper::models {
namespace {

using testing::EnableRandomLora;
using testing::TinyConfig;

// Mixed prompt lengths and candidate counts, candidates of 1..5 tokens.
std::vector<ScoringRequest> MixedBatch(uint64_t seed) {
  Rng rng(seed);
  std::vector<ScoringRequest> batch;
  for (int b = 0; b < 3; ++b) {
    ScoringRequest r;
    const int len = 5 + 9 * b;
    for (int t = 0; t < len; ++t) r.prompt.push_back(static_cast<int32_t>(1 + rng.Uniform(90)));
    const int k = 2 + 3 * b;
    for (int c = 0; c < k; ++c) {
      std::vector<int32_t> cand;
      const int m = 1 + static_cast<int>(rng.Uniform(5));
      for (int j = 0; j < m; ++j) cand.push_back(static_cast<int32_t>(1 + rng.Uniform(90)));
      r.candidates.push_back(cand);
    }
    batch.push_back(r);
  }
  return batch;
}

// ALFWorld-like candidates: shared prefixes ("go to cabinet 1" / "go to cabinet 2"), one
// candidate a prefix of another, a duplicate, and single-token ones.
std::vector<ScoringRequest> PrefixSharingBatch(uint64_t seed) {
  Rng rng(seed);
  std::vector<ScoringRequest> batch;
  const std::vector<std::vector<int32_t>> pool = {
      {5, 6, 7, 1},          {5, 6, 7, 2}, {5, 6, 7, 3}, {5, 6, 8, 1}, {5, 6, 9},   {10, 7, 1},
      {10, 7, 1, 11, 12, 2}, {10, 7},      {13},         {14},         {5, 6, 7, 2}};
  for (int b = 0; b < 4; ++b) {
    ScoringRequest r;
    const int len = 4 + 7 * b;
    for (int t = 0; t < len; ++t) r.prompt.push_back(static_cast<int32_t>(1 + rng.Uniform(90)));
    for (size_t c = 0; c < pool.size(); ++c)
      if (b == 3 ? c >= 8 : (c + b) % 4 != 3)
        r.candidates.push_back(pool[c]);  // b = 3: one-token only + the duplicate
    batch.push_back(r);
  }
  return batch;
}

// A fresh head predicts 0 everywhere; random weights make its comparison meaningful.
ValueHead RandomValueHead(int64_t hidden, int64_t width, uint64_t seed) {
  ValueHead head(hidden, width, seed);
  torch::NoGradGuard ng;
  for (auto& p : head->parameters()) p.copy_(torch::randn(p.sizes()) * 0.2);
  return head;
}

class ScorerEquivalenceTest : public ::testing::TestWithParam<bool> {};

TEST_P(ScorerEquivalenceTest, SharedEqualsNaive) {
  auto model = LlamaModelImpl::Random(TinyConfig(/*sliding_window=*/GetParam()), 11);
  EnableRandomLora(*model, 12);
  ActionScorer scorer(model, RandomValueHead(64, 32, 3), ScoreNormalisation::kTokenMean);
  torch::NoGradGuard no_grad;
  auto batch = MixedBatch(5);
  auto shared = scorer.Score(batch, ScoringMode::kShared);
  auto naive = scorer.Score(batch, ScoringMode::kNaive);
  ASSERT_TRUE(shared.ok()) << shared.status();
  ASSERT_TRUE(naive.ok()) << naive.status();
  ASSERT_EQ(shared->token_logprobs.sizes(), naive->token_logprobs.sizes());
  EXPECT_TRUE(torch::equal(shared->token_mask, naive->token_mask));
  const double d_tok = (shared->token_logprobs - naive->token_logprobs).abs().max().item<double>();
  EXPECT_LE(d_tok, 1e-4);
  auto finite = shared->candidate_mask;
  const double d_pi =
      (shared->log_probs.masked_select(finite) - naive->log_probs.masked_select(finite))
          .abs()
          .max()
          .item<double>();
  EXPECT_LE(d_pi, 1e-4);
  EXPECT_GT(shared->values.abs().max().item<double>(), 1e-3);
  EXPECT_LE((shared->values - naive->values).abs().max().item<double>(), 1e-4);
  EXPECT_LT(shared->tokens_processed, naive->tokens_processed);
  // The distribution over each prompt's candidates sums to one.
  auto total = shared->log_probs.exp().sum(-1);
  EXPECT_LT((total - 1).abs().max().item<double>(), 1e-5);
  // Log-probs are real numbers, not the masked sentinel.
  EXPECT_LT(shared->token_logprobs.masked_select(shared->token_mask).max().item<double>(), 0.0);
}

TEST_P(ScorerEquivalenceTest, TrieEqualsNaiveAndRunsFewerTokens) {
  auto model = LlamaModelImpl::Random(TinyConfig(/*sliding_window=*/GetParam()), 13);
  EnableRandomLora(*model, 14);
  ActionScorer scorer(model, RandomValueHead(64, 32, 4), ScoreNormalisation::kTokenMean);
  torch::NoGradGuard no_grad;
  for (const auto& batch : {PrefixSharingBatch(3), MixedBatch(6)}) {
    auto trie = scorer.Score(batch, ScoringMode::kTrie);
    auto rows = scorer.Score(batch, ScoringMode::kShared);
    auto naive = scorer.Score(batch, ScoringMode::kNaive);
    ASSERT_TRUE(trie.ok()) << trie.status();
    ASSERT_TRUE(rows.ok() && naive.ok());
    ASSERT_EQ(trie->token_logprobs.sizes(), naive->token_logprobs.sizes());
    EXPECT_TRUE(torch::equal(trie->token_mask, naive->token_mask));
    EXPECT_LE((trie->token_logprobs - naive->token_logprobs).abs().max().item<double>(), 1e-4);
    auto real = trie->candidate_mask;
    EXPECT_LE((trie->log_probs.masked_select(real) - naive->log_probs.masked_select(real))
                  .abs()
                  .max()
                  .item<double>(),
              1e-4);
    EXPECT_LE((trie->values - naive->values).abs().max().item<double>(), 1e-4);
    EXPECT_LE(trie->tokens_processed, rows->tokens_processed);
    EXPECT_LT(trie->token_logprobs.masked_select(trie->token_mask).max().item<double>(), 0.0);
  }
  // Identical candidates get identical scores; shared prefixes are run once.
  auto batch = PrefixSharingBatch(3);
  auto trie = scorer.Score(batch, ScoringMode::kTrie);
  auto rows = scorer.Score(batch, ScoringMode::kShared);
  ASSERT_TRUE(trie.ok() && rows.ok());
  const auto& cands = batch[0].candidates;
  const int64_t last = static_cast<int64_t>(cands.size()) - 1;  // {5, 6, 7, 2} again
  ASSERT_EQ(cands[last], cands[1]);
  EXPECT_EQ(trie->scores[0][last].item<float>(), trie->scores[0][1].item<float>());
  EXPECT_LT(trie->tokens_processed, rows->tokens_processed - 20);
}

TEST_P(ScorerEquivalenceTest, LoraGradientsAgree) {
  auto grads = [&](ScoringMode mode) {
    auto model = LlamaModelImpl::Random(TinyConfig(GetParam()), 21);
    EnableRandomLora(*model, 22);
    ActionScorer scorer(model, nullptr, ScoreNormalisation::kSum);
    auto batch = MixedBatch(9);
    for (const auto& r : PrefixSharingBatch(10)) batch.push_back(r);
    auto out = scorer.Score(batch, mode);
    EXPECT_TRUE(out.ok());
    // BC-style loss: -log pi(candidate 1) of every prompt.
    auto loss = -out->log_probs.select(1, 1).sum();
    loss.backward();
    std::vector<torch::Tensor> g;
    for (auto& p : model->TrainableParameters()) g.push_back(p.grad().clone());
    return g;
  };
  auto shared = grads(ScoringMode::kShared);
  auto trie = grads(ScoringMode::kTrie);
  auto naive = grads(ScoringMode::kNaive);
  ASSERT_EQ(shared.size(), naive.size());
  ASSERT_EQ(trie.size(), naive.size());
  double max_rel = 0, max_rel_trie = 0;
  for (size_t i = 0; i < shared.size(); ++i) {
    const double scale = naive[i].abs().max().item<double>() + 1e-8;
    max_rel = std::max(max_rel, (shared[i] - naive[i]).abs().max().item<double>() / scale);
    max_rel_trie = std::max(max_rel_trie, (trie[i] - naive[i]).abs().max().item<double>() / scale);
  }
  EXPECT_LE(max_rel, 1e-4);
  EXPECT_LE(max_rel_trie, 1e-4);
  double total = 0;
  for (auto& g : shared) total += g.abs().sum().item<double>();
  EXPECT_GT(total, 0) << "gradients must reach the LoRA weights";
}

INSTANTIATE_TEST_SUITE_P(LlamaAndSlidingWindow, ScorerEquivalenceTest, ::testing::Bool());

TEST(ActionScorerTest, SumVersusTokenMean) {
  auto model = LlamaModelImpl::Random(TinyConfig(), 31);
  torch::NoGradGuard no_grad;
  ActionScorer sum(model, nullptr, ScoreNormalisation::kSum),
      mean(model, nullptr, ScoreNormalisation::kTokenMean);
  auto batch = MixedBatch(3);
  auto a = sum.Score(batch), b = mean.Score(batch);
  auto lengths = a->token_mask.sum(-1).to(torch::kFloat32);
  auto expected = a->scores / lengths;
  auto m = a->candidate_mask;
  EXPECT_LT((expected.masked_select(m) - b->scores.masked_select(m)).abs().max().item<double>(),
            1e-6);
  EXPECT_TRUE(std::isinf(a->scores[0][a->scores.size(1) - 1].item<double>()))
      << "padding candidates score -inf";
}

TEST(ActionScorerTest, TemperatureDividesScoresBeforeTheSoftmax) {
  auto model = LlamaModelImpl::Random(TinyConfig(), 31);
  torch::NoGradGuard no_grad;
  ActionScorer plain(model, nullptr, ScoreNormalisation::kTokenMean),
      cold(model, nullptr, ScoreNormalisation::kTokenMean, 0.5);
  auto batch = MixedBatch(4);
  auto a = plain.Score(batch), b = cold.Score(batch);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_TRUE(torch::equal(a->scores, b->scores)) << "the scores themselves do not change";
  auto m = a->candidate_mask;
  auto expected = torch::log_softmax(a->scores / 0.5, -1);
  EXPECT_LT((expected.masked_select(m) - b->log_probs.masked_select(m)).abs().max().item<double>(), 1e-6);
  EXPECT_TRUE(torch::equal(a->log_probs.argmax(-1), b->log_probs.argmax(-1))) << "greedy choice unchanged";
  // Colder is sharper: the top candidate's probability rises in every row with a unique maximum.
  EXPECT_TRUE((b->log_probs.amax(-1) >= a->log_probs.amax(-1) - 1e-6).all().item<bool>());
  EXPECT_GT((b->log_probs.amax(-1) - a->log_probs.amax(-1)).max().item<double>(), 1e-3);
}

TEST(ActionScorerTest, BadInputIsNamed) {
  auto model = LlamaModelImpl::Random(TinyConfig(), 41);
  ActionScorer scorer(model, nullptr, ScoreNormalisation::kSum);
  struct Case {
    std::vector<ScoringRequest> batch;
    const char* needle;
  };
  std::vector<int32_t> long_prompt(255, 1);
  std::vector<Case> cases = {
      {{}, "empty batch"},
      {{{{}, {{1}}}}, "prompt 0 is empty"},
      {{{{1, 2}, {}}}, "no candidates"},
      {{{{1, 2}, {{3}, {}}}}, "candidate 1 is empty"},
      {{{{1, 2}, {{3, 500}}}}, "token id 500"},
      {{{{1, -1}, {{3}}}}, "token id -1"},
      {{{long_prompt, {{3, 4}}}}, "longer than the context"},
  };
  for (const auto& c : cases) {
    auto r = scorer.Score(c.batch);
    ASSERT_FALSE(r.ok()) << c.needle;
    EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_NE(r.status().message().find(c.needle), std::string::npos) << r.status();
  }
}

TEST(ActionScorerTest, BehaviourCloningStepsLowerTheLoss) {
  auto model = LlamaModelImpl::Random(TinyConfig(), 51);
  LoraOptions lora;
  lora.r = 8;
  lora.alpha = 16;
  lora.dropout = 0.0;
  model->EnableLora(lora);
  ActionScorer scorer(model, nullptr, ScoreNormalisation::kTokenMean);
  auto batch = MixedBatch(17);
  torch::optim::Adam opt(model->TrainableParameters(), torch::optim::AdamOptions(1e-2));
  double first = 0, last = 0;
  for (int step = 0; step < 12; ++step) {
    auto out = scorer.Score(batch);
    ASSERT_TRUE(out.ok());
    auto loss = -out->log_probs.select(1, 0).mean();  // expert action = candidate 0
    if (step == 0) first = loss.item<double>();
    last = loss.item<double>();
    opt.zero_grad();
    loss.backward();
    opt.step();
  }
  EXPECT_LT(last, first * 0.7) << "first " << first << " last " << last;
}

}  // namespace
}  // namespace viper::models
