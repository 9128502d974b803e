#include "learner/demonstrations.h"

#include <filesystem>
#include <fstream>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <torch/torch.h>

#include "agent/episode_runner.h"
#include "captioner_service/fake_captioner.h"
#include "learner/bc_trainer.h"
#include "nlohmann/json.hpp"
#include "tests/agent/test_policy.h"

namespace viper::learner {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

void WriteJson(const fs::path& path, const nlohmann::json& j) {
  fs::create_directories(path.parent_path());
  std::ofstream(path) << j.dump(1);
}

nlohmann::json DemoStep(int t, const std::string& action, std::vector<std::string> admissible, bool done = false) {
  return {{"t", t},
          {"frame", "frame_00" + std::to_string(t) + ".png"},
          {"observation", "text observation " + std::to_string(t)},
          {"description", "ground truth " + std::to_string(t)},
          {"admissible", admissible},
          {"action", action},
          {"reward", done ? 1.0 : 0.0},
          {"done", done}};
}

// The layout `viper expert --out` writes: manifest.json + <split>_<index>/episode.json. One won
// episode (look, go, an inadmissible command, take) and one lost episode whose folder is absent
// (lost episodes must not be read at all).
std::string MakeDemos() {
  const std::string dir = agent::testing::TestDir("demos");
  WriteJson(fs::path(dir) / "manifest.json",
            {{"format", "viper-demos/1"},
             {"episodes",
              {{{"dir", "train_0000"}, {"won", true}, {"task_type", "pick_and_place_simple"}},
               {{"dir", "train_0001"}, {"won", false}, {"task_type", "pick_and_place_simple"}}}}});
  const std::vector<std::string> at_start = {"go to countertop 1", "look", "inventory"};
  const std::vector<std::string> at_counter = {"look", "take apple 1 from countertop 1", "go to fridge 1"};
  WriteJson(fs::path(dir) / "train_0000" / "episode.json",
            {{"format", "viper-demo/1"},
             {"goal", "put a clean apple in fridge"},
             {"task_type", "pick_and_place_simple"},
             {"won", true},
             {"steps",
              {DemoStep(0, "look", at_start), DemoStep(1, "go to countertop 1", at_start),
               DemoStep(2, "examine apple 1", at_counter),  // not admissible: no decision
               DemoStep(3, "take apple 1 from countertop 1", at_counter, true)}}});
  return dir;
}

// Options that load a fresh MakeDemos() folder.
DemonstrationOptions FreshDemos(Perception perception, bool drop_look_inventory = true) {
  DemonstrationOptions o;
  o.demos_dir = MakeDemos();
  o.perception = perception;
  o.drop_look_inventory = drop_look_inventory;
  return o;
}

TEST(DemonstrationsTest, TextOracleDropsLookAndKeepsHistory) {
  DemonstrationOptions o = FreshDemos(Perception::kTextOracle);
  auto d = LoadDemonstrations(o);
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_EQ(d->episodes, 1);
  EXPECT_EQ(d->captioned_frames, 0);
  ASSERT_EQ(d->steps.size(), 2u);
  EXPECT_EQ(d->task_types, (std::vector<std::string>{"pick_and_place_simple", "pick_and_place_simple"}));

  const protocol::StepRecord& go = d->steps[0];
  EXPECT_EQ(go.goal, "put a clean apple in fridge");
  EXPECT_EQ(go.description, "text observation 1");
  EXPECT_EQ(go.candidates, (std::vector<std::string>{"go to countertop 1", "look", "inventory"}));
  EXPECT_EQ(go.chosen, 0);
  EXPECT_EQ(go.past_actions, std::vector<std::string>{"look"});  // the dropped look still happened
  EXPECT_FALSE(go.done);

  const protocol::StepRecord& take = d->steps[1];
  EXPECT_EQ(take.description, "text observation 3");
  EXPECT_EQ(take.chosen, 1);
  EXPECT_EQ(take.candidates[take.chosen], "take apple 1 from countertop 1");
  EXPECT_EQ(take.past_actions, (std::vector<std::string>{"look", "go to countertop 1", "examine apple 1"}));
  EXPECT_TRUE(take.done);
  EXPECT_FLOAT_EQ(take.reward, 1.0f);
}

TEST(DemonstrationsTest, GroundTruthAndKeepingLook) {
  DemonstrationOptions o = FreshDemos(Perception::kGroundTruth, /*drop_look_inventory=*/false);
  auto d = LoadDemonstrations(o);
  ASSERT_TRUE(d.ok()) << d.status();
  ASSERT_EQ(d->steps.size(), 3u);
  EXPECT_EQ(d->steps[0].description, "ground truth 0");
  EXPECT_EQ(d->steps[0].chosen, 1);  // "look"
  EXPECT_TRUE(d->steps[0].past_actions.empty());
  EXPECT_EQ(d->steps[1].description, "ground truth 1");
  EXPECT_EQ(d->steps[2].description, "ground truth 3");
}

TEST(DemonstrationsTest, Errors) {
  DemonstrationOptions o;
  o.demos_dir = agent::testing::TestDir("no_demos");
  o.perception = Perception::kTextOracle;
  auto missing = LoadDemonstrations(o);
  ASSERT_FALSE(missing.ok());
  EXPECT_THAT(std::string(missing.status().message()), HasSubstr((fs::path(o.demos_dir) / "manifest.json").string()));

  o.demos_dir = MakeDemos();
  o.perception = Perception::kCaption;  // no captioner given, no captions.json
  auto no_captioner = LoadDemonstrations(o);
  EXPECT_EQ(no_captioner.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(no_captioner.status().message()), HasSubstr("captioner"));

  // Only lost episodes: nothing to learn from.
  WriteJson(fs::path(o.demos_dir) / "manifest.json", {{"episodes", {{{"dir", "train_0001"}, {"won", false}}}}});
  o.perception = Perception::kTextOracle;
  EXPECT_EQ(LoadDemonstrations(o).status().code(), absl::StatusCode::kInvalidArgument);

  WriteJson(fs::path(o.demos_dir) / "manifest.json", {{"format", "viper-demos/1"}});
  auto no_list = LoadDemonstrations(o);
  EXPECT_THAT(std::string(no_list.status().message()), HasSubstr("episodes"));

  EXPECT_EQ(*ParsePerception("ground_truth"), Perception::kGroundTruth);
  EXPECT_STREQ(PerceptionName(Perception::kTextOracle), "text_oracle");
  EXPECT_THAT(std::string(ParsePerception("vision").status().message()), HasSubstr("vision"));
}

// The text-oracle demonstrations (look kept) and a perturbed tiny policy to score them.
class TinyPolicyOnDemosTest : public ::testing::Test {
 protected:
  void SetUp() override {
    torch::set_num_threads(1);
    auto loaded = LoadDemonstrations(FreshDemos(Perception::kTextOracle, /*drop_look_inventory=*/false));
    ASSERT_TRUE(loaded.ok()) << loaded.status();
    demos_ = std::move(*loaded);
    d = &demos_;
    policy = agent::testing::LoadTiny();
    ASSERT_NE(policy, nullptr);
    agent::testing::Perturb(*policy, 6);
  }
  Demonstrations demos_;
  Demonstrations* d = nullptr;
  std::unique_ptr<agent::Policy> policy;
};

TEST_F(TinyPolicyOnDemosTest, EvaluateNllOnATinyPolicyIsFiniteAndBatchIndependent) {

  auto one = EvaluateNll(*policy, d->steps, 1);
  auto all = EvaluateNll(*policy, d->steps, 8);
  ASSERT_TRUE(one.ok()) << one.status();
  ASSERT_TRUE(all.ok()) << all.status();
  EXPECT_TRUE(std::isfinite(one->first));
  EXPECT_GT(one->first, 0.0);
  EXPECT_GE(one->second, 0.0);
  EXPECT_LE(one->second, 1.0);
  EXPECT_NEAR(one->first, all->first, 1e-5);
  EXPECT_DOUBLE_EQ(one->second, all->second);

  // The mean of -log pi(chosen) computed by hand.
  double want = 0;
  for (const auto& s : d->steps) {
    torch::NoGradGuard ng;
    auto out = policy->Score({agent::DecisionOf(s)});
    ASSERT_TRUE(out.ok());
    want -= out->log_probs[0][s.chosen].item<double>();
  }
  EXPECT_NEAR(one->first, want / d->steps.size(), 1e-5);
}

TEST_F(TinyPolicyOnDemosTest, LanguageModelNllEqualsEachPromptPlusActionRunAsOneSequence) {
  torch::NoGradGuard no_grad;

  std::vector<agent::Decision> decisions;
  std::vector<int64_t> chosen;
  for (const auto& s : d->steps) {
    decisions.push_back(agent::DecisionOf(s));
    chosen.push_back(s.chosen);
  }
  auto out = policy->Score(decisions);
  ASSERT_TRUE(out.ok()) << out.status();
  models::LlamaModelImpl& model = policy->scorer().model();
  const double got = LanguageModelNll(model, *out, torch::tensor(chosen, torch::kInt64)).item<double>();

  // By hand: each prompt + its chosen action as one sequence through the plain decoder.
  double nll = 0;
  int64_t predicted = 0;
  for (size_t i = 0; i < decisions.size(); ++i) {
    auto request = policy->Tokenise(decisions[i]);
    ASSERT_TRUE(request.ok());
    std::vector<int64_t> seq(request->prompt.begin(), request->prompt.end());
    for (int32_t id : request->candidates[chosen[i]]) seq.push_back(id);
    const int64_t T = seq.size();
    auto ids = torch::tensor(seq, torch::kInt64).view({1, T});
    auto hidden = model.Forward(model.Embed(ids), torch::arange(T, torch::kInt64).view({1, T}),
                                torch::ones({1, T}, torch::kBool), nullptr, nullptr);
    auto logp = torch::log_softmax(model.Logits(hidden[0]).to(torch::kFloat32), -1);
    for (int64_t t = 0; t + 1 < T; ++t) nll -= logp[t][seq[t + 1]].item<double>();
    predicted += T - 1;
  }
  ASSERT_GT(predicted, 0);
  EXPECT_NEAR(got, nll / predicted, 1e-5);
  // A wrong choice changes it: the action tokens are part of the loss.
  std::vector<int64_t> other(chosen);
  for (size_t i = 0; i < other.size(); ++i) other[i] = (other[i] + 1) % decisions[i].candidates.size();
  EXPECT_GT(std::abs(LanguageModelNll(model, *out, torch::tensor(other, torch::kInt64)).item<double>() - got), 1e-6);
}

TEST(DemonstrationsTest, CaptionsAreReusedOnlyForTheSameModelAndFrameBytes) {
  DemonstrationOptions o;
  o.demos_dir = MakeDemos();
  const fs::path dir(o.demos_dir);
  auto write_frame = [&](int t, int grey) {
    cv::Mat img(8, 8, CV_8UC3, cv::Scalar(grey, grey, grey));
    ASSERT_TRUE(cv::imwrite((dir / "train_0000" / ("frame_00" + std::to_string(t) + ".png")).string(), img));
  };
  for (int t = 0; t < 4; ++t) write_frame(t, 10 * (t + 1));
  captioner_service::FakeCaptioner fake;
  o.perception = Perception::kCaption;
  o.captioner = &fake;
  auto first = LoadDemonstrations(o);
  ASSERT_TRUE(first.ok()) << first.status();
  EXPECT_EQ(first->captioned_frames, 4);  // every frame of the won episode
  EXPECT_EQ(first->steps[0].description, "mean colour 20 20 20");

  auto again = LoadDemonstrations(o);
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ(again->captioned_frames, 0);
  EXPECT_EQ(again->steps[0].description, "mean colour 20 20 20");

  // The folder rewritten with other frames under the same names: those are captioned afresh.
  write_frame(1, 77);
  auto rewritten = LoadDemonstrations(o);
  ASSERT_TRUE(rewritten.ok()) << rewritten.status();
  EXPECT_EQ(rewritten->captioned_frames, 1);
  EXPECT_EQ(rewritten->steps[0].description, "mean colour 77 77 77");
  EXPECT_EQ(rewritten->steps[1].description, "mean colour 40 40 40");

  // Another model: everything again.
  captioner_service::FakeCaptionerOptions other_options;
  other_options.model_id = "fake-captioner/other";
  captioner_service::FakeCaptioner other(other_options);
  o.captioner = &other;
  auto other_model = LoadDemonstrations(o);
  ASSERT_TRUE(other_model.ok()) << other_model.status();
  EXPECT_EQ(other_model->captioned_frames, 4);
}

}  // namespace
}  // namespace viper::learner
