#include "learner/checkpoint.h"

#include <filesystem>
#include <fstream>

#include <gtest/gtest.h>
#include <torch/torch.h>

#include "learner/ppo.h"
#include "tests/agent/test_policy.h"

namespace viper::learner {
namespace {

namespace fs = std::filesystem;
using agent::testing::LoadTiny;
using agent::testing::Perturb;
using agent::testing::SampleDecision;

nlohmann::json Config(double clip = 0.2) {
  return {{"seed", 1}, {"ppo", {{"clip", clip}, {"epochs", 1}}}, {"policy", {{"base", "tiny"}}}};
}

PpoOptions Options() {
  PpoOptions o;
  o.epochs = 1;
  o.minibatch_size = 3;  // 6 samples: 2 optimizer steps
  o.learning_rate = 1e-3;
  return o;
}

torch::Tensor LogProbs(const agent::Policy& p) {
  torch::NoGradGuard ng;
  auto out = p.Score({SampleDecision(0), SampleDecision(1)});
  EXPECT_TRUE(out.ok()) << out.status();
  return torch::where(out->candidate_mask, out->log_probs, torch::zeros_like(out->log_probs));
}

// Null when the optimizer holds no state for `p`.
const torch::optim::AdamParamState* AdamState(torch::optim::Optimizer& opt, const torch::Tensor& p) {
  // libtorch keys the per-parameter state by the TensorImpl address.
  auto it = opt.state().find(p.unsafeGetTensorImpl());
  if (it == opt.state().end()) return nullptr;
  return static_cast<const torch::optim::AdamParamState*>(it->second.get());
}

class CheckpointTest : public ::testing::Test {
 protected:
  void SetUp() override {
    torch::set_num_threads(1);
    root_ = agent::testing::TestDir(::testing::UnitTest::GetInstance()->current_test_info()->name());
  }
  std::string root_;
};

TEST_F(CheckpointTest, RoundTripRestoresPolicyOptimizerAndState) {
  auto a = LoadTiny(5);
  ASSERT_NE(a, nullptr);
  Perturb(*a, 1);
  PpoTrainer ta(a.get(), Options());
  ASSERT_TRUE(ta.Update(agent::testing::SyntheticEpisodes(2, 3), 3).ok());  // gives Adam a state

  LearnerState st;
  st.policy_version = 3;
  st.updates = 7;
  st.wal_consumed_offset = 123456789012ULL;
  st.rng_counter = 42;
  st.counters = {{"episodes_used", 10}, {"env_steps", 250}};
  ASSERT_TRUE(WriteCheckpoint(root_, st, *a, ta.optimizer(), Config(), 3).ok());
  const auto latest = LatestCheckpoint(root_);
  ASSERT_TRUE(latest.has_value());
  EXPECT_EQ(*latest, (fs::path(root_) / "ckpt-00000007").string());
  // Nothing temporary is left behind.
  for (const auto& e : fs::directory_iterator(root_)) EXPECT_EQ(e.path().filename().string().rfind(".tmp", 0), std::string::npos);

  auto b = LoadTiny(9);  // other LoRA A / value head: only the checkpoint can make it match
  ASSERT_NE(b, nullptr);
  PpoTrainer tb(b.get(), Options());
  ASSERT_GT((LogProbs(*a) - LogProbs(*b)).abs().max().item<float>(), 1e-4);
  auto read = ReadCheckpoint(*latest, b.get(), &tb.optimizer(), Config());
  ASSERT_TRUE(read.ok()) << read.status();
  EXPECT_EQ(read->policy_version, 3);
  EXPECT_EQ(read->updates, 7);
  EXPECT_EQ(read->wal_consumed_offset, 123456789012ULL);
  EXPECT_EQ(read->rng_counter, 42u);
  EXPECT_EQ(read->counters, st.counters);
  EXPECT_EQ((LogProbs(*a) - LogProbs(*b)).abs().max().item<float>(), 0.0f);

  const auto& pa = ta.parameters();
  const auto& pb = tb.parameters();
  ASSERT_EQ(pa.size(), pb.size());
  for (size_t i = 0; i < pa.size(); ++i) {
    SCOPED_TRACE(i);
    ASSERT_TRUE(torch::equal(pa[i], pb[i]));
    const auto* sa = AdamState(ta.optimizer(), pa[i]);
    const auto* sb = AdamState(tb.optimizer(), pb[i]);
    ASSERT_NE(sa, nullptr);
    ASSERT_NE(sb, nullptr) << "Adam state not restored";
    EXPECT_EQ(sa->step(), sb->step());
    EXPECT_EQ(sa->step(), 2);
    EXPECT_TRUE(torch::equal(sa->exp_avg(), sb->exp_avg()));
    EXPECT_TRUE(torch::equal(sa->exp_avg_sq(), sb->exp_avg_sq()));
  }
  // One more identical step: with a fresh Adam (step 0, no moments) the results would differ.
  for (auto* params : {&pa, &pb}) {
    for (const auto& p : *params) p.mutable_grad() = torch::sin(p.detach() * 3.0) * 0.01;
  }
  ta.optimizer().step();
  tb.optimizer().step();
  for (size_t i = 0; i < pa.size(); ++i) EXPECT_TRUE(torch::equal(pa[i], pb[i])) << i;
  EXPECT_EQ((LogProbs(*a) - LogProbs(*b)).abs().max().item<float>(), 0.0f);
}

TEST_F(CheckpointTest, KeepsTheLastTwoAndIgnoresIncompleteFolders) {
  auto a = LoadTiny();
  ASSERT_NE(a, nullptr);
  torch::optim::Adam opt(a->Parameters(false), torch::optim::AdamOptions(1e-3));
  EXPECT_FALSE(LatestCheckpoint(root_).has_value());
  EXPECT_FALSE(LatestCheckpoint(root_ + "/does_not_exist").has_value());
  for (int64_t u : {1, 2, 3}) {
    LearnerState st;
    st.updates = u;
    ASSERT_TRUE(WriteCheckpoint(root_, st, *a, opt, Config(), /*keep_last=*/2).ok());
  }
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(root_)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  EXPECT_EQ(names, (std::vector<std::string>{"ckpt-00000002", "ckpt-00000003"}));

  // A crash mid-write leaves a .tmp folder (even a complete-looking one) and a rename target
  // without state.json: neither is a checkpoint.
  const fs::path tmp = fs::path(root_) / ".tmp-ckpt-00000009-999";
  fs::copy(fs::path(root_) / "ckpt-00000003", tmp);
  ASSERT_TRUE(fs::exists(tmp / "state.json"));
  const fs::path partial = fs::path(root_) / "ckpt-00000010";
  fs::copy(fs::path(root_) / "ckpt-00000003", partial);
  fs::remove(partial / "state.json");
  EXPECT_EQ(LatestCheckpoint(root_), (fs::path(root_) / "ckpt-00000003").string());

  // The incomplete folders do not count toward keep_last either.
  LearnerState st;
  st.updates = 4;
  ASSERT_TRUE(WriteCheckpoint(root_, st, *a, opt, Config(), 2).ok());
  EXPECT_EQ(LatestCheckpoint(root_), (fs::path(root_) / "ckpt-00000004").string());
  EXPECT_TRUE(fs::exists(fs::path(root_) / "ckpt-00000003"));
  EXPECT_FALSE(fs::exists(fs::path(root_) / "ckpt-00000002"));
}

TEST_F(CheckpointTest, ADifferentConfigIsRejectedNamingTheKey) {
  auto a = LoadTiny(5);
  ASSERT_NE(a, nullptr);
  Perturb(*a, 2);
  torch::optim::Adam opt(a->Parameters(false), torch::optim::AdamOptions(1e-3));
  LearnerState st;
  st.updates = 1;
  ASSERT_TRUE(WriteCheckpoint(root_, st, *a, opt, Config(0.2), 2).ok());
  auto b = LoadTiny(9);
  ASSERT_NE(b, nullptr);
  const auto before = LogProbs(*b);
  auto read = ReadCheckpoint(*LatestCheckpoint(root_), b.get(), nullptr, Config(0.3));
  ASSERT_EQ(read.status().code(), absl::StatusCode::kFailedPrecondition) << read.status();
  const std::string msg(read.status().message());
  EXPECT_NE(msg.find("ppo.clip"), std::string::npos) << msg;
  EXPECT_NE(msg.find("0.2"), std::string::npos) << msg;
  EXPECT_NE(msg.find("0.3"), std::string::npos) << msg;
  EXPECT_EQ(msg.find("ppo.epochs"), std::string::npos) << msg;
  EXPECT_EQ((LogProbs(*b) - before).abs().max().item<float>(), 0.0f) << "a rejected checkpoint must not load";

  // Without an optimizer the policy still loads.
  ASSERT_TRUE(ReadCheckpoint(*LatestCheckpoint(root_), b.get(), nullptr, Config(0.2)).ok());
  EXPECT_EQ((LogProbs(*b) - LogProbs(*a)).abs().max().item<float>(), 0.0f);
}

TEST(ConfigDifferencesTest, NamesNestedChangedAddedAndRemovedKeys) {
  EXPECT_TRUE(ConfigDifferences(Config(), Config()).empty());
  const auto d = ConfigDifferences(Config(0.2), Config(0.3));
  ASSERT_EQ(d.size(), 1u);
  EXPECT_EQ(d[0].rfind("ppo.clip: 0.2", 0), 0u) << d[0];
  EXPECT_NE(d[0].find("0.3"), std::string::npos);

  nlohmann::json now = Config();
  now["ppo"].erase("epochs");
  now["learner"] = {{"ranks", 2}};
  const auto d2 = ConfigDifferences(Config(), now);
  ASSERT_EQ(d2.size(), 2u);
  EXPECT_EQ(d2[0].rfind("learner: absent in the checkpoint", 0), 0u) << d2[0];
  EXPECT_EQ(d2[1].rfind("ppo.epochs: 1 in the checkpoint, absent now", 0), 0u) << d2[1];
}

}  // namespace
}  // namespace viper::learner
