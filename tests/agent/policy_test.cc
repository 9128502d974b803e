#include "agent/policy.h"

#include <filesystem>

#include <gtest/gtest.h>
#include <torch/torch.h>

#include "agent/tiny_policy.h"
#include "agent/weights.h"
#include "tests/agent/test_policy.h"

namespace viper::agent {
namespace {

namespace fs = std::filesystem;
using testing::LoadTiny;
using testing::MaxAbsDiff;
using testing::Perturb;
using testing::SampleDecision;

class PolicyTest : public ::testing::Test {
 protected:
  void SetUp() override { torch::set_num_threads(1); }
};

models::ScoringOutput MustScore(const Policy& p, const std::vector<Decision>& d) {
  torch::NoGradGuard ng;
  auto out = p.Score(d);
  EXPECT_TRUE(out.ok()) << out.status();
  return out.ok() ? *out : models::ScoringOutput{};
}

// log_probs with -inf padding replaced by 0, so two outputs can be compared by subtraction.
torch::Tensor Finite(const models::ScoringOutput& o) {
  return torch::where(o.candidate_mask, o.log_probs, torch::zeros_like(o.log_probs));
}

TEST(WordPiecesTest, SplitsWordsAndPunctuation) {
  EXPECT_EQ(WordPieces("put pot 1 in/on countertop 1."),
            (std::vector<std::string>{"put", "pot", "1", "in", "/", "on", "countertop", "1", "."}));
  EXPECT_EQ(WordPieces("  Next Action:\n"), (std::vector<std::string>{"Next", "Action", ":"}));
  EXPECT_EQ(WordPieces("a,b ..c_d"), (std::vector<std::string>{"a", ",", "b", "..", "c_d"}));
  EXPECT_TRUE(WordPieces(" \t ").empty());
}

TEST_F(PolicyTest, TokeniserKnowsEveryWordOfTheVocabulary) {
  auto p = LoadTiny();
  ASSERT_NE(p, nullptr);
  const int32_t unk = p->tokenizer().TokenToId("<unk>");
  const auto ids = p->tokenizer().Encode("put pot 1 in/on countertop 1.", false);
  EXPECT_EQ(ids.size(), 9u);
  for (int32_t id : ids) EXPECT_NE(id, unk);
  auto req = p->Tokenise(SampleDecision(1));
  ASSERT_TRUE(req.ok()) << req.status();
  EXPECT_EQ(req->candidates.size(), 4u);
  EXPECT_EQ(req->candidates[0].size(), 4u);  // go to countertop 1
  for (int32_t id : req->prompt) EXPECT_NE(id, unk);
}

TEST_F(PolicyTest, ScoreGivesADistributionOverTheCandidates) {
  auto p = LoadTiny();
  ASSERT_NE(p, nullptr);
  Perturb(*p, 1);
  const auto out = MustScore(*p, {SampleDecision(0), SampleDecision(1)});
  ASSERT_EQ(out.log_probs.sizes(), (std::vector<int64_t>{2, 4}));
  const auto mask = out.candidate_mask;
  EXPECT_TRUE(mask[0][2].item<bool>());
  EXPECT_FALSE(mask[0][3].item<bool>());  // decision 0 has 3 candidates
  const auto probs = torch::where(mask, out.log_probs.exp(), torch::zeros_like(out.log_probs));
  for (int b = 0; b < 2; ++b) EXPECT_NEAR(probs[b].sum().item<double>(), 1.0, 1e-5) << "decision " << b;
  EXPECT_TRUE(torch::isfinite(Finite(out)).all().item<bool>());
  ASSERT_TRUE(out.values.defined());
  EXPECT_EQ(out.values.sizes(), (std::vector<int64_t>{2}));
  EXPECT_TRUE(torch::isfinite(out.values).all().item<bool>());
  // The perturbed adapter makes the candidates differ (a constant distribution would pass the sum check).
  EXPECT_GT((out.log_probs[0].slice(0, 0, 3) - out.log_probs[0][0]).abs().max().item<float>(), 1e-6);

  Decision none = SampleDecision(0);
  none.candidates.clear();
  EXPECT_FALSE(p->Score({none}).ok());
}

TEST_F(PolicyTest, ExportApplyRoundTripMakesPoliciesScoreAlike) {
  auto a = LoadTiny(5), b = LoadTiny(7);
  ASSERT_NE(a, nullptr);
  ASSERT_NE(b, nullptr);
  Perturb(*a, 1);
  const std::vector<Decision> d = {SampleDecision(0), SampleDecision(1)};
  const auto before = MustScore(*b, d);
  const auto want = MustScore(*a, d);
  ASSERT_GT(MaxAbsDiff(Finite(before), Finite(want)), 1e-4) << "the policies should differ before the copy";

  const protocol::WeightSet set = ExportWeights(*a, 3);
  EXPECT_EQ(set.version, 3);
  const auto named = a->NamedTrainable();
  ASSERT_EQ(set.tensors.size(), named.size());
  for (size_t i = 0; i < named.size(); ++i) {
    EXPECT_EQ(set.tensors[i].name, named[i].first);
    EXPECT_EQ(set.tensors[i].dtype, "F32");
    EXPECT_EQ(set.tensors[i].shape, named[i].second.sizes().vec());
    EXPECT_EQ(set.tensors[i].bytes.size(), named[i].second.numel() * 4u);
  }
  bool has_value_head = false, has_lora = false;
  for (const auto& t : set.tensors) {
    has_value_head |= t.name.rfind("value_head.", 0) == 0;
    has_lora |= t.name.find("lora_B") != std::string::npos;
  }
  EXPECT_TRUE(has_value_head);
  EXPECT_TRUE(has_lora);

  ASSERT_TRUE(ApplyWeights(b.get(), set).ok());
  const auto got = MustScore(*b, d);
  EXPECT_EQ(MaxAbsDiff(Finite(got), Finite(want)), 0.0f);
  EXPECT_EQ(MaxAbsDiff(got.values, want.values), 0.0f);
}

class BadWeightsTest : public PolicyTest {
 protected:
  void SetUp() override {
    PolicyTest::SetUp();
    a_ = LoadTiny(5);
    b_ = LoadTiny(7);
    ASSERT_NE(a_, nullptr);
    ASSERT_NE(b_, nullptr);
    Perturb(*a_, 1);
    set_ = ExportWeights(*a_, 1);
    before_ = MustScore(*b_, {SampleDecision(1)});
  }
  // The bad tensor is last, so a partial copy would already have changed the others.
  void ExpectRejectedAndUnchanged() {
    const absl::Status s = ApplyWeights(b_.get(), set_);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << s;
    const auto after = MustScore(*b_, {SampleDecision(1)});
    EXPECT_EQ(MaxAbsDiff(Finite(after), Finite(before_)), 0.0f);
    EXPECT_EQ(MaxAbsDiff(after.values, before_.values), 0.0f);
  }
  std::unique_ptr<Policy> a_, b_;
  protocol::WeightSet set_;
  models::ScoringOutput before_;
};

TEST_F(BadWeightsTest, WrongShapeChangesNothing) {
  auto& last = set_.tensors.back();
  int64_t n = 1;
  for (int64_t d : last.shape) n *= d;
  last.shape = {n, 1, 1};  // same bytes, different shape
  ExpectRejectedAndUnchanged();
}

TEST_F(BadWeightsTest, UnknownNameChangesNothing) {
  set_.tensors.back().name = "value_head.no_such_tensor";
  ExpectRejectedAndUnchanged();
}

TEST_F(BadWeightsTest, WrongByteCountChangesNothing) {
  set_.tensors.back().bytes.resize(set_.tensors.back().bytes.size() + 4);
  ExpectRejectedAndUnchanged();
}

TEST_F(BadWeightsTest, WrongDtypeChangesNothing) {
  set_.tensors.back().dtype = "BF16";
  ExpectRejectedAndUnchanged();
}

TEST_F(PolicyTest, SavedAdapterLoadsAsACheckpoint) {
  auto a = LoadTiny(5);
  ASSERT_NE(a, nullptr);
  Perturb(*a, 2);
  const std::string dir = testing::TestDir("adapter_ckpt");
  ASSERT_TRUE(a->SaveAdapter(dir).ok());
  EXPECT_TRUE(fs::exists(fs::path(dir) / "value_head.safetensors"));
  EXPECT_FALSE(fs::exists(fs::path(dir) / "config.json"));
  // A different seed: everything that matters must come from the folder.
  auto b = LoadPolicyCheckpoint(dir, "", testing::TinyOptions(9));
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_EQ((*b)->base_dir(), testing::TinyBaseDir());
  const std::vector<Decision> d = {SampleDecision(0), SampleDecision(1)};
  const auto want = MustScore(*a, d), got = MustScore(**b, d);
  EXPECT_EQ(MaxAbsDiff(Finite(got), Finite(want)), 0.0f);
  EXPECT_EQ(MaxAbsDiff(got.values, want.values), 0.0f);

  EXPECT_EQ(LoadPolicyCheckpoint(testing::TinyBaseDir(), "", testing::TinyOptions()).status().code(),
            absl::StatusCode::kNotFound);  // a base folder has no adapter_config.json
}

TEST_F(PolicyTest, SavedBaseAndAdapterFolderLoadsItsOwnBase) {
  auto a = LoadTiny(5);
  ASSERT_NE(a, nullptr);
  Perturb(*a, 3);
  // Change the base too: loading the original base named in adapter_config.json would then differ.
  {
    torch::NoGradGuard ng;
    for (auto& p : a->model().named_parameters()) {
      if (p.key().find("lora_") == std::string::npos) p.value().add_(0.05);
    }
  }
  const std::string dir = testing::TestDir("base_ckpt");
  ASSERT_TRUE(a->SaveBase(dir).ok());
  ASSERT_TRUE(a->SaveAdapter(dir).ok());
  EXPECT_TRUE(fs::exists(fs::path(dir) / "config.json"));
  EXPECT_TRUE(fs::exists(fs::path(dir) / "tokenizer.json"));
  auto b = LoadPolicyCheckpoint(dir, "", testing::TinyOptions(9));
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_EQ((*b)->base_dir(), dir);
  const std::vector<Decision> d = {SampleDecision(0), SampleDecision(1)};
  const auto want = MustScore(*a, d), got = MustScore(**b, d);
  EXPECT_LE(MaxAbsDiff(Finite(got), Finite(want)), 1e-6f);
  EXPECT_LE(MaxAbsDiff(got.values, want.values), 1e-6f);

  // base_override wins over the folder's own base: the original base scores differently.
  auto c = LoadPolicyCheckpoint(dir, testing::TinyBaseDir(), testing::TinyOptions(9));
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_GT(MaxAbsDiff(Finite(MustScore(**c, d)), Finite(want)), 1e-4f);
}

}  // namespace
}  // namespace viper::agent
