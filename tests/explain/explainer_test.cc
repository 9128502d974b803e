// The explainer end to end on the tiny models: an episode's steps carry attributions, concepts
// with heatmaps, verdicts and a report; bad game indices and absent concepts are clear errors.
#include "explain/explainer.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "explain/concepts.h"
#include "explain/report/report.h"
#include "tests/agent/test_policy.h"
#include "tests/explain/test_captioner.h"

namespace viper::explain {
namespace {

using ::testing::HasSubstr;

class ExplainerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    captioner_ = testing::LoadTinyCaptioner();
    ASSERT_NE(captioner_, nullptr);
    policy_ = agent::testing::LoadTiny();
    ASSERT_NE(policy_, nullptr);
    agent::testing::Perturb(*policy_, 7);
    options_.ig.n_steps = 8;  // the quadrature itself is tested elsewhere; keep this fast
    options_.ig.internal_batch_size = 8;
    options_.max_steps = 2;
  }
  std::unique_ptr<captioner_service::FlorenceCaptioner> captioner_;
  std::unique_ptr<agent::Policy> policy_;
  ExplainOptions options_;
};

TEST_F(ExplainerTest, ExplainsEveryStepAndWritesTheReport) {
  // The barely trained captioner says arbitrary things, so the checks are about structure: every
  // step fully explained, whatever the captions mention.
  Explainer explainer(policy_.get(), captioner_.get(), options_);
  auto episode = explainer.Explain(env::Split::kValidUnseen, 0);
  ASSERT_TRUE(episode.ok()) << episode.status();
  ASSERT_EQ(episode->steps.size(), 2u);
  EXPECT_EQ(episode->ig_steps, 8);
  EXPECT_EQ(episode->ig_method, "gausslegendre");
  for (const ExplainedStep& s : episode->steps) {
    EXPECT_EQ(s.frame.type(), CV_8UC3);
    EXPECT_FALSE(s.caption.empty());
    EXPECT_FALSE(s.ground_truth.empty());
    EXPECT_EQ(s.words.size(), SplitWords(s.caption).size());
    ASSERT_FALSE(s.candidates.empty());
    ASSERT_GE(s.chosen, 0);
    ASSERT_LT(s.chosen, static_cast<int>(s.candidates.size()));
    // Greedy: the chosen action has the largest probability.
    for (const auto& c : s.candidates)
      EXPECT_LE(c.probability, s.candidates[s.chosen].probability + 1e-9);
    EXPECT_FALSE(s.verdict_reason.empty());
    EXPECT_FALSE(s.feedback.empty());
    EXPECT_EQ(s.baseline_heatmap.size(), s.frame.size());
    for (const ConceptLocalisation& c : s.concepts) {
      EXPECT_EQ(c.heatmap.size(), s.frame.size());
      EXPECT_FALSE(c.concept_word.empty());
      if (c.truth.visible) EXPECT_GE(c.iou, 0.0);
    }
  }
  const std::string dir =
      (std::filesystem::temp_directory_path() / "viper_explainer_test").string();
  std::filesystem::remove_all(dir);
  ASSERT_TRUE(WriteReport(*episode, dir).ok());
  std::ifstream html(dir + "/report.html");
  std::string text((std::istreambuf_iterator<char>(html)), std::istreambuf_iterator<char>());
  EXPECT_THAT(text, HasSubstr(episode->goal));
  std::filesystem::remove_all(dir);
  const ExplainScores scores = ScoreExplanations({*episode});
  EXPECT_EQ(scores.steps, 2);
  EXPECT_EQ(scores.episodes, 1);
}

TEST_F(ExplainerTest, GameOutOfRangeNamesTheRange) {
  Explainer explainer(policy_.get(), captioner_.get(), options_);
  auto episode = explainer.Explain(env::Split::kValidUnseen, 100000);
  ASSERT_FALSE(episode.ok());
  EXPECT_THAT(std::string(episode.status().message()),
              HasSubstr("out of range for split valid_unseen (0..133)"));
}

TEST_F(ExplainerTest, ConceptInNoCaptionIsAnError) {
  options_.concept_phrase = "purple elephant";
  options_.max_steps = 1;
  options_.baseline = false;
  Explainer explainer(policy_.get(), captioner_.get(), options_);
  auto episode = explainer.Explain(env::Split::kValidUnseen, 0);
  ASSERT_FALSE(episode.ok());
  EXPECT_THAT(std::string(episode.status().message()),
              HasSubstr("\"purple elephant\" is not in any of the 1 captions"));
}

TEST(FindPhraseTest, WholeWordsCaseAndPunctuation) {
  const std::string caption = "A counter top with an apple, two mugs and a pineapple.";
  auto span = FindPhrase(caption, "Apple");
  ASSERT_TRUE(span.ok());
  EXPECT_EQ(caption.substr(span->begin, span->end - span->begin), "apple,");
  auto two = FindPhrase(caption, "counter top");
  ASSERT_TRUE(two.ok());
  EXPECT_EQ(two->begin, 2u);
  auto missing = FindPhrase(caption, "egg");
  ASSERT_FALSE(missing.ok());
  EXPECT_THAT(std::string(missing.status().message()),
              HasSubstr("concept \"egg\" is not in the caption"));
  EXPECT_FALSE(FindPhrase(caption, "pine").ok());  // not a word of its own
}

}  // namespace
}  // namespace viper::explain
