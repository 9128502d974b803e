// Attribution through the real tiny models: token spans, concept mentions, action -> words and
// concept -> pixels, with the completeness gap that METHOD.md asks for (50 Gauss-Legendre steps).
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>

#include "absl/strings/match.h"
#include "env/game.h"
#include "env/household_env.h"
#include "env/renderer.h"
#include "explain/concepts.h"
#include "explain/pixel_attribution.h"
#include "explain/token_spans.h"
#include "explain/word_attribution.h"
#include "models/tokenizers/hf_tokenizer.h"
#include "tests/agent/test_policy.h"
#include "tests/explain/test_captioner.h"

namespace viper::explain {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;

agent::Decision MugDecision() {
  agent::Decision d;
  d.goal = "put a clean apple in fridge";
  d.description = "You see a countertop 1, a fridge 1, an apple 1 and a pot 1.";
  d.past_actions = {"go to countertop 1"};
  d.candidates = {"go to countertop 1", "take apple 1 from countertop 1", "look", "open fridge 1"};
  return d;
}

TEST(TokenSpansTest, WordsMapToTheirPieces) {
  auto policy = agent::testing::LoadTiny();
  ASSERT_NE(policy, nullptr);
  const std::string text = "You see an apple 1, a fridge 1.";
  const std::vector<ByteSpan> words = SplitWords(text);
  ASSERT_EQ(words.size(), 8u);
  EXPECT_EQ(text.substr(words[3].begin, words[3].end - words[3].begin), "apple");
  auto ranges = TokenRangesOf(policy->tokenizer(), text, words);
  ASSERT_TRUE(ranges.ok()) << ranges.status();
  // "1," is two pieces under the Whitespace pre-tokenizer ("1" and ","); the rest one each.
  const std::vector<int32_t> ids = policy->tokenizer().Encode(text, false);
  EXPECT_EQ((*ranges)[4].end - (*ranges)[4].begin, 2);
  EXPECT_EQ((*ranges)[3].end - (*ranges)[3].begin, 1);
  EXPECT_EQ(ids[(*ranges)[3].begin], policy->tokenizer().Encode("apple", false)[0]);
  EXPECT_EQ(ranges->back().end, static_cast<int>(ids.size()));
  for (size_t i = 1; i < ranges->size(); ++i) EXPECT_EQ((*ranges)[i].begin, (*ranges)[i - 1].end);
  EXPECT_FALSE(TokenRangesOf(policy->tokenizer(), text, {{5, 3}}).ok());
  EXPECT_FALSE(TokenRangesOf(policy->tokenizer(), text, {{0, 200}}).ok());
}

TEST(ConceptsTest, FindsMultiWordPluralAndCountedMentions) {
  auto m =
      FindConcepts("A counter top with two mugs, an apple and a desk lamp on it. A knife is held.");
  ASSERT_EQ(m.size(), 5u);
  EXPECT_EQ(m[0].type, "counter top");
  EXPECT_EQ(m[0].num_words, 2);
  EXPECT_EQ(m[1].type, "mug");
  EXPECT_EQ(m[1].count, 2);
  EXPECT_EQ(m[2].type, "apple");
  EXPECT_EQ(m[2].count, 1);
  EXPECT_EQ(m[3].type, "desk lamp");
  EXPECT_EQ(m[4].type, "knife");
  EXPECT_TRUE(FindConcepts("nothing known here").empty());
}

TEST(ConceptsTest, TruthComesFromTheRenderer) {
  auto set = env::GameSet::Create(env::Split::kValidUnseen, env::kDefaultGenerationSeed);
  ASSERT_TRUE(set.ok());
  auto game = set->Generate(0);
  ASSERT_TRUE(game.ok());
  env::HouseholdEnv household;
  household.Reset(*game);
  const env::Frame frame = env::Renderer(300).Render(household);
  ASSERT_FALSE(frame.entities.empty());
  const std::string type = frame.entities[0].type;
  const ConceptTruth truth = TruthOf(frame, type);
  EXPECT_TRUE(truth.visible);
  EXPECT_GE(truth.boxes.size(), 1u);
  EXPECT_GT(cv::countNonZero(truth.mask), 0);
  EXPECT_FALSE(TruthOf(frame, "no such thing").visible);
}

TEST(WordAttributionTest, CompletenessGapWithinOnePercentAtFiftyGaussLegendreSteps) {
  auto policy = agent::testing::LoadTiny();
  ASSERT_NE(policy, nullptr);
  agent::testing::Perturb(*policy, 3);
  for (int chosen : {0, 1, 3}) {
    auto a = AttributeActionToWords(*policy, MugDecision(), chosen, {.n_steps = 50});
    ASSERT_TRUE(a.ok()) << a.status();
    EXPECT_GT(std::abs(a->ig.delta()), 1e-4) << chosen;
    EXPECT_LE(std::abs(a->ig.completeness_gap), 0.01 * std::abs(a->ig.delta()))
        << "gap " << a->ig.completeness_gap << " delta " << a->ig.delta();
    ASSERT_EQ(a->words.size(), SplitWords(MugDecision().description).size());
    double word_sum = 0;
    for (const auto& w : a->words) word_sum += w.score;
    EXPECT_NEAR(word_sum, a->ig.attribution.sum().item<double>(), 1e-4);
    double p = 0;
    for (const auto& c : a->candidates) p += c.probability;
    EXPECT_NEAR(p, 1.0, 1e-5);
  }
}

TEST(WordAttributionTest, RanksTheOneTokenTheModelDependsOnFirst) {
  // Zero the embeddings of every description word except "apple": the policy's output then
  // depends on the description through that token only (zero embeddings give zero keys, values
  // and MLP inputs in a bias-free Llama), so it must carry all of the attribution.
  auto policy = agent::testing::LoadTiny();
  ASSERT_NE(policy, nullptr);
  agent::testing::Perturb(*policy, 4);
  const agent::Decision d = MugDecision();
  agent::Decision probe = d;
  probe.description =
      "You see an apple and the pot.";  // no goal/template/candidate words but "apple"
  torch::Tensor embed;
  for (const auto& p : policy->model().named_parameters(true)) {
    if (absl::StrContains(p.key(), "embed")) embed = p.value();
  }
  ASSERT_TRUE(embed.defined());
  {
    torch::NoGradGuard ng;
    const std::set<int32_t> keep = {policy->tokenizer().Encode("apple", false)[0]};
    std::set<int32_t> fixed;  // goal, template and candidate tokens stay: they are not attributed
    for (const std::string& t :
         {d.goal, std::string("Goal: Current Observation: Past Actions: Next Action:"),
          d.past_actions[0], d.candidates[0], d.candidates[1], d.candidates[2], d.candidates[3]}) {
      for (int32_t id : policy->tokenizer().Encode(t, false)) fixed.insert(id);
    }
    for (int32_t id : policy->tokenizer().Encode(probe.description, false)) {
      if (!keep.count(id) && !fixed.count(id)) embed[id].zero_();
    }
    // A larger "apple" makes its (only) influence clearly measurable.
    for (int32_t id : keep) embed[id].mul_(20);
  }
  auto a = AttributeActionToWords(*policy, probe, 1, {.n_steps = 50});
  ASSERT_TRUE(a.ok()) << a.status();
  int best = 0;
  for (size_t i = 0; i < a->words.size(); ++i) {
    if (std::abs(a->words[i].score) > std::abs(a->words[best].score)) best = static_cast<int>(i);
  }
  EXPECT_EQ(a->words[best].word, "apple");
  EXPECT_GT(std::abs(a->words[best].score), 1e-4);
  for (const auto& w : a->words) {
    if (w.word != "apple") EXPECT_EQ(w.score, 0.0) << w.word;
  }
  EXPECT_NEAR(a->words[best].score, a->ig.delta(), std::abs(a->ig.delta()) * 0.01 + 1e-6);
}

TEST(WordAttributionTest, BadInputIsAClearError) {
  auto policy = agent::testing::LoadTiny();
  ASSERT_NE(policy, nullptr);
  auto out_of_range = AttributeActionToWords(*policy, MugDecision(), 9, {});
  ASSERT_FALSE(out_of_range.ok());
  EXPECT_THAT(std::string(out_of_range.status().message()), HasSubstr("outside the 4 candidates"));
  agent::Decision empty = MugDecision();
  empty.description = "";
  EXPECT_FALSE(AttributeActionToWords(*policy, empty, 0, {}).ok());
}

class PixelAttributionTest : public ::testing::Test {
 protected:
  void SetUp() override {
    captioner_ = testing::LoadTinyCaptioner();
    ASSERT_NE(captioner_, nullptr);
    auto set = env::GameSet::Create(env::Split::kValidUnseen, env::kDefaultGenerationSeed);
    ASSERT_TRUE(set.ok());
    auto game = set->Generate(1);
    ASSERT_TRUE(game.ok());
    env::HouseholdEnv household;
    household.Reset(*game);
    frame_ = env::Renderer(300).Render(household);
    image_.width = frame_.rgb.cols;
    image_.height = frame_.rgb.rows;
    image_.rgb.assign(reinterpret_cast<const char*>(frame_.rgb.data), frame_.rgb.total() * 3);
  }
  std::unique_ptr<captioner_service::FlorenceCaptioner> captioner_;
  env::Frame frame_;
  captioner_service::Image image_;
};

TEST_F(PixelAttributionTest, CompletenessGapWithinOnePercentAtFiftyGaussLegendreSteps) {
  // The ground-truth description is in the captioner's vocabulary; attribute one of its nouns.
  const std::string caption = frame_.description;
  const auto mentions = FindConcepts(caption);
  ASSERT_FALSE(mentions.empty()) << caption;
  auto a =
      AttributeCaptionSpanToPixels(*captioner_, image_, "<DETAILED_CAPTION>", caption,
                                   mentions[0].span, {.n_steps = 50, .internal_batch_size = 25});
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_GT(std::abs(a->ig.delta()), 1e-4);
  EXPECT_LE(std::abs(a->ig.completeness_gap), 0.01 * std::abs(a->ig.delta()))
      << "gap " << a->ig.completeness_gap << " delta " << a->ig.delta();
  EXPECT_EQ(a->heatmap.rows, captioner_->processor().height);
  EXPECT_EQ(a->heatmap.type(), CV_32FC1);
  double lo, hi;
  cv::minMaxLoc(a->heatmap, &lo, &hi);
  EXPECT_GE(lo, 0);
  EXPECT_GT(hi, 0);
}

TEST_F(PixelAttributionTest, SpanOutsideTheCaptionIsAnError) {
  auto a =
      AttributeCaptionSpanToPixels(*captioner_, image_, "<DETAILED_CAPTION>", "a mug", {3, 40}, {});
  ASSERT_FALSE(a.ok());
  EXPECT_THAT(std::string(a.status().message()), HasSubstr("not inside the caption"));
}

TEST_F(PixelAttributionTest, BaselineActionGradientCoversTheImage) {
  auto policy = agent::testing::LoadTiny();
  ASSERT_NE(policy, nullptr);
  agent::testing::Perturb(*policy, 5);
  agent::Decision d = MugDecision();
  d.description = frame_.description;
  auto g = ActionPixelGradient(*captioner_, image_, "<DETAILED_CAPTION>", *policy, d, 1);
  ASSERT_TRUE(g.ok()) << g.status();
  EXPECT_EQ(g->rows, captioner_->processor().height);
  EXPECT_GT(cv::sum(*g)[0], 0);
}

}  // namespace
}  // namespace viper::explain
