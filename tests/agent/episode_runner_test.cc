#include "agent/episode_runner.h"

#include <algorithm>
#include <cmath>

#include <gtest/gtest.h>
#include <torch/torch.h>

#include "agent/describer.h"
#include "agent/evaluation.h"
#include "agent/prompt.h"
#include "env/catalog.h"
#include "env/service/env_batch.h"
#include "tests/agent/test_policy.h"

namespace viper::agent {
namespace {

struct Played {
  std::vector<protocol::Episode> episodes;
  int64_t env_steps = 0;
  uint64_t next_seq = 0;
};

Played Play(Describer* describer, int games, int num_envs, bool render) {
  env::LocalEnvBatch envs(num_envs);
  RandomChooser chooser(42);
  RunnerOptions ro;
  ro.num_envs = num_envs;
  ro.env.render = render;
  ro.env.image_size = 64;
  ro.actor_id = "actor-7";
  ro.incarnation = 4;
  EpisodeRunner runner(&envs, describer, &chooser, ro);
  int next = 0;
  Played out;
  const absl::Status s = runner.Run(
      [&]() -> std::optional<GameRef> {
        if (next >= games) return std::nullopt;
        return GameRef{env::Split::kTrain, next++};
      },
      [&](protocol::Episode e) {
        out.episodes.push_back(std::move(e));
        return absl::OkStatus();
      });
  EXPECT_TRUE(s.ok()) << s;
  out.env_steps = runner.env_steps();
  out.next_seq = runner.next_seq();
  EXPECT_EQ(runner.episodes(), static_cast<int64_t>(out.episodes.size()));
  return out;
}

TEST(EpisodeRunnerTest, RandomTextOracleEpisodesAreWellFormed) {
  torch::set_num_threads(1);
  constexpr int kGames = 7;  // more games than slots: slots are reused
  auto describer = MakeTextOracleDescriber();
  const Played p = Play(describer.get(), kGames, 3, /*render=*/false);
  ASSERT_EQ(p.episodes.size(), static_cast<size_t>(kGames));
  EXPECT_EQ(p.next_seq, static_cast<uint64_t>(kGames));

  std::vector<uint64_t> seqs;
  int64_t steps = 0;
  for (const protocol::Episode& e : p.episodes) {
    SCOPED_TRACE(e.game);
    EXPECT_EQ(e.id.actor_id, "actor-7");
    EXPECT_EQ(e.id.incarnation, 4u);
    seqs.push_back(e.id.seq);
    env::TaskType t;
    EXPECT_TRUE(env::ParseTaskType(e.task_type, &t)) << e.task_type;
    EXPECT_FALSE(e.game.empty());
    ASSERT_FALSE(e.steps.empty());
    EXPECT_LE(e.steps.size(), 30u);  // the default episode cap
    std::vector<std::string> history;
    for (size_t i = 0; i < e.steps.size(); ++i) {
      const protocol::StepRecord& s = e.steps[i];
      ASSERT_FALSE(s.candidates.empty());
      ASSERT_GE(s.chosen, 0);
      ASSERT_LT(s.chosen, static_cast<int>(s.candidates.size()));
      EXPECT_EQ(s.done, i + 1 == e.steps.size()) << "step " << i;
      EXPECT_LE(s.past_actions.size(), static_cast<size_t>(kMaxPastActions));
      EXPECT_EQ(s.past_actions, RecentActions(history)) << "step " << i;
      EXPECT_FALSE(s.goal.empty());
      EXPECT_FALSE(s.description.empty());
      EXPECT_NEAR(s.behaviour_logp, -std::log(static_cast<float>(s.candidates.size())), 1e-5);
      history.push_back(s.candidates[s.chosen]);
    }
    // Won episodes end early with a reward; lost ones run to the cap.
    if (e.won) EXPECT_GT(e.steps.back().reward, 0.f);
    else EXPECT_EQ(e.steps.size(), 30u);
    steps += static_cast<int64_t>(e.steps.size());
  }
  std::sort(seqs.begin(), seqs.end());
  for (int i = 0; i < kGames; ++i) EXPECT_EQ(seqs[i], static_cast<uint64_t>(i));
  EXPECT_EQ(p.env_steps, steps);
  // At least one long episode shows the window really is capped at 5.
  bool saw_full_window = false;
  for (const auto& e : p.episodes) {
    for (const auto& s : e.steps) saw_full_window |= s.past_actions.size() == static_cast<size_t>(kMaxPastActions);
  }
  EXPECT_TRUE(saw_full_window);
}

TEST(EpisodeRunnerTest, GroundTruthDescriberSwitchesRenderingOn) {
  torch::set_num_threads(1);
  auto describer = MakeGroundTruthDescriber();
  // render=false in the options: the runner must turn it on, or Describe fails.
  const Played p = Play(describer.get(), 1, 1, /*render=*/false);
  ASSERT_EQ(p.episodes.size(), 1u);
  EXPECT_FALSE(p.episodes[0].steps[0].description.empty());
}

TEST(EpisodeRunnerTest, CallbackErrorEndsTheRun) {
  env::LocalEnvBatch envs(2);
  RandomChooser chooser(1);
  auto describer = MakeTextOracleDescriber();
  RunnerOptions ro;
  ro.num_envs = 2;
  ro.env.render = false;
  EpisodeRunner runner(&envs, describer.get(), &chooser, ro);
  int next = 0;
  const absl::Status s = runner.Run(
      [&]() -> std::optional<GameRef> { return next < 4 ? std::optional<GameRef>(GameRef{env::Split::kTrain, next++}) : std::nullopt; },
      [](protocol::Episode) { return absl::AbortedError("stop"); });
  EXPECT_EQ(s.code(), absl::StatusCode::kAborted);
  EXPECT_EQ(runner.episodes(), 1);
}

TEST(PolicyChooserTest, GreedyTakesTheArgmaxAndSamplingFollowsPi) {
  torch::set_num_threads(1);
  auto policy = testing::LoadTiny();
  ASSERT_NE(policy, nullptr);
  testing::Perturb(*policy, 8);
  const std::vector<Decision> d = {testing::SampleDecision(0), testing::SampleDecision(1)};
  torch::NoGradGuard ng;
  auto out = policy->Score(d);
  ASSERT_TRUE(out.ok()) << out.status();

  PolicyChooser greedy(policy.get(), /*greedy=*/true, 1);
  auto g = greedy.Choose(d);
  ASSERT_TRUE(g.ok()) << g.status();
  ASSERT_EQ(g->size(), 2u);
  for (int b = 0; b < 2; ++b) {
    const int k = static_cast<int>(d[b].candidates.size());
    const auto lp = out->log_probs[b].slice(0, 0, k);
    EXPECT_EQ((*g)[b].index, lp.argmax().item<int64_t>()) << b;
    EXPECT_FLOAT_EQ((*g)[b].logp, lp[(*g)[b].index].item<float>());
    EXPECT_FLOAT_EQ((*g)[b].value, out->values[b].item<float>());
  }

  // Frequencies of 2000 draws for decision 1 (4 candidates) against pi.
  PolicyChooser sampler(policy.get(), /*greedy=*/false, 5);
  std::vector<int> counts(4, 0);
  constexpr int kDraws = 500;
  for (int i = 0; i < kDraws; ++i) {
    auto c = sampler.Choose({d[1], d[1], d[1], d[1]});
    ASSERT_TRUE(c.ok());
    for (const Choice& x : *c) {
      ASSERT_GE(x.index, 0);
      ASSERT_LT(x.index, 4);
      ++counts[x.index];
    }
  }
  for (int i = 0; i < 4; ++i) {
    const double p = std::exp(out->log_probs[1][i].item<double>());
    EXPECT_NEAR(counts[i] / (4.0 * kDraws), p, 0.04) << "candidate " << i;
  }
}

TEST(EvaluationTest, ExpertSolvesTheFirstValidUnseenGamesAndRandomDoesWorse) {
  torch::set_num_threads(1);
  EvaluationOptions o;
  o.split = env::Split::kValidUnseen;
  o.max_games = 12;
  o.num_envs = 4;
  auto expert = EvaluateExpert(o);
  ASSERT_TRUE(expert.ok()) << expert.status();
  EXPECT_EQ(expert->episodes(), 12);
  EXPECT_DOUBLE_EQ(expert->average_success(), 1.0);
  for (int t = 0; t < env::kNumTaskTypes; ++t) {
    if (!std::isnan(expert->success(t))) {
      EXPECT_DOUBLE_EQ(expert->success(t), 1.0) << t;
      EXPECT_GT(expert->mean_success_length(t), 0.0);
    }
  }

  auto describer = MakeTextOracleDescriber();
  RandomChooser chooser(3);
  auto random = Evaluate(o, describer.get(), &chooser);
  ASSERT_TRUE(random.ok()) << random.status();
  EXPECT_EQ(random->episodes(), 12);
  EXPECT_LT(random->average_success(), expert->average_success());

  const nlohmann::json j = random->ToJson();
  EXPECT_EQ(j["episodes"], 12);
  ASSERT_TRUE(j["per_task"].is_object());
  EXPECT_EQ(j["per_task"].size(), static_cast<size_t>(env::kNumTaskTypes));
  int episodes = 0;
  for (env::TaskType t : env::kAllTaskTypes) {
    const std::string name(env::TaskTypeName(t));
    ASSERT_TRUE(j["per_task"].contains(name)) << name;
    episodes += j["per_task"][name]["episodes"].get<int>();
  }
  EXPECT_EQ(episodes, 12);

  const std::string table = FormatTable({{"expert", *expert}, {"random", *random}});
  for (env::TaskType t : env::kAllTaskTypes) {
    EXPECT_NE(table.find(std::string(env::TaskTypeShortName(t))), std::string::npos) << env::TaskTypeShortName(t);
  }
  EXPECT_NE(table.find("expert"), std::string::npos);
  EXPECT_NE(table.find("random"), std::string::npos);
  EXPECT_NE(table.find("Avg"), std::string::npos);
  EXPECT_NE(table.find(" 1.00 |"), std::string::npos);  // the expert's average
}

TEST(SuccessTableTest, CountsPerTaskAndAverage) {
  SuccessTable t;
  EXPECT_TRUE(std::isnan(t.average_success()));
  t.Add("pick_and_place_simple", true, 10);
  t.Add("pick_and_place_simple", false, 30);
  t.Add("Cool", true, 6);  // short names parse too
  t.Add("not_a_task", true, 1);  // ignored
  EXPECT_EQ(t.episodes(), 3);
  EXPECT_DOUBLE_EQ(t.success(static_cast<int>(env::TaskType::kPickAndPlace)), 0.5);
  EXPECT_DOUBLE_EQ(t.mean_success_length(static_cast<int>(env::TaskType::kPickAndPlace)), 10.0);
  EXPECT_DOUBLE_EQ(t.success(static_cast<int>(env::TaskType::kCool)), 1.0);
  EXPECT_TRUE(std::isnan(t.success(static_cast<int>(env::TaskType::kHeat))));
  EXPECT_DOUBLE_EQ(t.average_success(), 0.75);
  const auto j = t.ToJson();
  EXPECT_EQ(j["per_task"].size(), 6u);
  EXPECT_TRUE(j["per_task"]["pick_heat_then_place_in_recep"]["success"].is_null());
  EXPECT_EQ(j["per_task"]["pick_and_place_simple"]["wins"], 1);
  EXPECT_DOUBLE_EQ(j["average_success"].get<double>(), 0.75);
}

}  // namespace
}  // namespace viper::agent
