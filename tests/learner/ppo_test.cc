#include "learner/ppo.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cmath>
#include <thread>

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <torch/torch.h>

#include "agent/episode_runner.h"
#include "learner/collective.h"
#include "tests/agent/test_policy.h"

namespace viper::learner {
namespace {

using agent::testing::LoadTiny;
using agent::testing::Perturb;
using agent::testing::SyntheticEpisodes;

class PpoTest : public ::testing::Test {
 protected:
  void SetUp() override { torch::set_num_threads(1); }
};

protocol::StepRecord Step(float reward, float value, bool done) {
  protocol::StepRecord s;
  s.reward = reward;
  s.value = value;
  s.done = done;
  return s;
}

TEST_F(PpoTest, GaeMatchesAHandComputedEpisode) {
  protocol::Episode e;
  e.steps = {Step(0.0f, 0.5f, false), Step(0.5f, 0.2f, false), Step(1.0f, -0.1f, true)};
  protocol::Episode one;
  one.steps = {Step(0.0f, 0.3f, true)};
  // Named: samples point into these episodes.
  const std::vector<protocol::Episode> episodes = {e, one};
  const auto samples = BuildPpoSamples(episodes, 0.9, 0.8);
  ASSERT_EQ(samples.size(), 4u);
  // delta_t = r_t + gamma V_{t+1} - V_t (V after the terminal step = 0); A_t = delta_t + gamma lambda A_{t+1}.
  // delta2 = 1 + 0 + 0.1 = 1.1              A2 = 1.1
  // delta1 = 0.5 + 0.9 * -0.1 - 0.2 = 0.21  A1 = 0.21 + 0.72 * 1.1 = 1.002
  // delta0 = 0 + 0.9 * 0.2 - 0.5 = -0.32    A0 = -0.32 + 0.72 * 1.002 = 0.40144
  const float want_adv[] = {0.40144f, 1.002f, 1.1f, -0.3f};
  const float want_ret[] = {0.90144f, 1.202f, 1.0f, 0.0f};
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(samples[i].advantage, want_adv[i], 1e-5) << i;
    EXPECT_NEAR(samples[i].ret, want_ret[i], 1e-5) << i;
  }
  // Samples point at their steps, in episode order; the second episode does not see the first.
  EXPECT_EQ(samples[0].step, &episodes[0].steps[0]);
  EXPECT_EQ(samples[2].step, &episodes[0].steps[2]);
  EXPECT_EQ(samples[3].step, &episodes[1].steps[0]);
}

protocol::Episode OneStep(const std::string& task, bool won) {
  protocol::Episode e;
  e.task_type = task;
  e.won = won;
  e.steps = {Step(won ? 1.0f : 0.0f, 0.7f, true)};
  return e;
}

TEST_F(PpoTest, TaskMeanBaselineIsTheLeaveOneOutMeanOfTheSameTaskType) {
  const std::vector<protocol::Episode> episodes = {OneStep("heat", true), OneStep("heat", false), OneStep("heat", true),
                                             OneStep("cool", true)};
  const auto b = TaskMeanBaselines(episodes);
  ASSERT_EQ(b.size(), 4u);
  EXPECT_DOUBLE_EQ(b[0], 0.5);  // the other heats: lost, won
  EXPECT_DOUBLE_EQ(b[1], 1.0);  // won, won
  EXPECT_DOUBLE_EQ(b[2], 0.5);
  EXPECT_DOUBLE_EQ(b[3], 2.0 / 3);  // the only cool: all the others
  EXPECT_EQ(TaskMeanBaselines({OneStep("heat", true)}), std::vector<double>{0.0});
  // The baseline replaces the critic's 0.7 as V: A = r - b on a one-step episode.
  const auto samples = BuildPpoSamples(episodes, 0.99, 0.95, &b);
  EXPECT_NEAR(samples[0].advantage, 0.5, 1e-6);
  EXPECT_NEAR(samples[1].advantage, -1.0, 1e-6);
  EXPECT_NEAR(samples[3].advantage, 1.0 / 3, 1e-6);
  EXPECT_NEAR(samples[1].ret, 0.0, 1e-6);
  EXPECT_NEAR(BuildPpoSamples(episodes, 0.99, 0.95)[0].advantage, 0.3, 1e-6);  // without: 1 - 0.7
}

TEST_F(PpoTest, UnknownBaselineIsRefused) {
  auto policy = LoadTiny();
  ASSERT_NE(policy, nullptr);
  PpoOptions o;
  o.baseline = "median";
  PpoTrainer trainer(policy.get(), o);
  auto st = trainer.Update(SyntheticEpisodes(2, 2), 1);
  EXPECT_EQ(st.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(std::string(st.status().message()).find("median"), std::string::npos) << st.status();
}

TEST_F(PpoTest, ExplainedVarianceIsOneForAPerfectCriticAndZeroForAConstant) {
  // Two one-step episodes (return = reward): a critic that knows them, then one that guesses 0.5.
  std::vector<protocol::Episode> episodes(2);
  episodes[0].steps = {Step(1.0f, 1.0f, true)};
  episodes[1].steps = {Step(0.0f, 0.0f, true)};
  EXPECT_NEAR(ExplainedVariance(BuildPpoSamples(episodes, 0.99, 0.95)), 1.0, 1e-9);
  episodes[0].steps[0].value = episodes[1].steps[0].value = 0.5f;
  EXPECT_NEAR(ExplainedVariance(BuildPpoSamples(episodes, 0.99, 0.95)), 0.0, 1e-9);
  // Backwards: worse than a constant is negative.
  episodes[0].steps[0].value = 0.0f;
  episodes[1].steps[0].value = 1.0f;
  EXPECT_LT(ExplainedVariance(BuildPpoSamples(episodes, 0.99, 0.95)), 0.0);
}

std::vector<torch::Tensor> Snapshot(const std::vector<torch::Tensor>& params) {
  std::vector<torch::Tensor> out;
  for (const auto& p : params) out.push_back(p.detach().clone());
  return out;
}

TEST_F(PpoTest, UpdateChangesTheTrainableParametersAndReportsFiniteStats) {
  auto policy = LoadTiny();
  ASSERT_NE(policy, nullptr);
  Perturb(*policy, 1);
  PpoOptions o;
  o.epochs = 2;
  o.minibatch_size = 6;  // 20 samples: 6, 6, 6, 2
  o.learning_rate = 1e-3;
  PpoTrainer trainer(policy.get(), o);
  ASSERT_FALSE(trainer.parameters().empty());
  for (const auto& p : trainer.parameters()) EXPECT_TRUE(p.requires_grad());
  // Only LoRA + value head: the frozen base is not handed to the optimizer.
  EXPECT_EQ(trainer.parameters().size(), policy->NamedTrainable().size());
  const auto before = Snapshot(trainer.parameters());

  auto stats = trainer.Update(SyntheticEpisodes(4, 5), /*shuffle_seed=*/9);
  ASSERT_TRUE(stats.ok()) << stats.status();
  EXPECT_EQ(stats->samples, 20);
  EXPECT_EQ(stats->minibatches, 8);
  for (double v : {stats->policy_loss, stats->value_loss, stats->entropy, stats->approx_kl, stats->clip_fraction,
                   stats->grad_norm}) {
    EXPECT_TRUE(std::isfinite(v)) << v;
  }
  EXPECT_GT(stats->entropy, 0);
  EXPECT_GT(stats->grad_norm, 0);
  EXPECT_GE(stats->approx_kl, 0);
  int changed = 0;
  for (size_t i = 0; i < before.size(); ++i) {
    EXPECT_TRUE(torch::isfinite(trainer.parameters()[i]).all().item<bool>());
    changed += !torch::equal(before[i], trainer.parameters()[i]);
  }
  EXPECT_EQ(changed, static_cast<int>(before.size())) << "every trainable tensor should move";

  EXPECT_EQ(trainer.Update({}, 1).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST_F(PpoTest, TargetKlStopsTheUpdateOnceThePolicyHasMovedTooFar) {
  auto run = [](double target_kl) {
    auto policy = LoadTiny();
    Perturb(*policy, 1);
    PpoOptions o;
    o.epochs = 6;
    o.minibatch_size = 5;  // 20 samples: 4 minibatches per epoch, 24 in all
    o.learning_rate = 0.05;
    o.target_kl = target_kl;
    PpoTrainer trainer(policy.get(), o);
    auto stats = trainer.Update(SyntheticEpisodes(4, 5), /*shuffle_seed=*/9);
    EXPECT_TRUE(stats.ok()) << stats.status();
    return *stats;
  };
  const PpoStats off = run(0);
  EXPECT_FALSE(off.stopped_early);
  EXPECT_EQ(off.minibatches, 24);
  const PpoStats on = run(1e-4);
  EXPECT_TRUE(on.stopped_early);
  EXPECT_LT(on.minibatches, 24);
  const PpoStats loose = run(1e9);  // a bound never reached changes nothing
  EXPECT_FALSE(loose.stopped_early);
  EXPECT_EQ(loose.minibatches, 24);
}

// Episodes of the previous version (max_policy_lag 1) carry behaviour log-probs far from the
// current policy; the KL stop measures how far *this* update moved, so it must not fire on them
// before a single step.
TEST_F(PpoTest, LaggedBehaviourDoesNotStopTheUpdateBeforeItStarts) {
  auto policy = LoadTiny();
  Perturb(*policy, 1);
  auto episodes = SyntheticEpisodes(4, 5);
  for (auto& e : episodes) {
    for (auto& s : e.steps) s.behaviour_logp -= 1.0f;  // KL to behaviour ~0.7, far above the bound
  }
  PpoOptions o;
  o.epochs = 2;
  o.minibatch_size = 5;  // 20 samples: 8 minibatches
  o.learning_rate = 1e-5;
  o.target_kl = 0.01;
  PpoTrainer trainer(policy.get(), o);
  auto stats = trainer.Update(episodes, /*shuffle_seed=*/3);
  ASSERT_TRUE(stats.ok()) << stats.status();
  EXPECT_FALSE(stats->stopped_early);
  EXPECT_EQ(stats->minibatches, 8);
  EXPECT_LT(stats->approx_kl, 1e-3);  // reported against the update's starting policy
}

// A one-step bandit on one decision: only candidate 1 is rewarded. Every candidate is tried
// equally often with the current policy's log-probabilities as behaviour; a few updates must
// move probability onto the rewarded action (and the critic towards the mean reward).
TEST_F(PpoTest, UpdatesMoveProbabilityOntoTheRewardedAction) {
  auto policy = LoadTiny();
  ASSERT_NE(policy, nullptr);
  Perturb(*policy, 2);
  const agent::Decision d = agent::testing::SampleDecision(0);
  auto scored = [&] {
    auto out = policy->Score({d});
    EXPECT_TRUE(out.ok()) << out.status();
    return *out;
  };
  PpoOptions o;
  o.epochs = 2;
  o.minibatch_size = 6;
  o.learning_rate = 1e-2;
  PpoTrainer trainer(policy.get(), o);
  const auto initial = scored();
  const double p_before = initial.log_probs[0][1].exp().item<double>();
  for (int update = 0; update < 6; ++update) {
    const auto now = scored();
    std::vector<protocol::Episode> episodes;
    for (int rep = 0; rep < 2; ++rep) {
      for (int c = 0; c < static_cast<int>(d.candidates.size()); ++c) {
        protocol::Episode e;
        protocol::StepRecord s;
        s.goal = d.goal;
        s.description = d.description;
        s.candidates = d.candidates;
        s.chosen = c;
        s.behaviour_logp = now.log_probs[0][c].item<float>();
        s.value = now.values[0].item<float>();
        s.done = true;
        s.reward = c == 1 ? 1.0f : 0.0f;
        e.won = c == 1;
        e.steps.push_back(s);
        episodes.push_back(std::move(e));
      }
    }
    ASSERT_TRUE(trainer.Update(episodes, /*shuffle_seed=*/update).ok());
  }
  const auto final_out = scored();
  const double p_after = final_out.log_probs[0][1].exp().item<double>();
  EXPECT_GT(p_after, p_before + 0.1) << "pi(rewarded) " << p_before << " -> " << p_after;
  // Mean reward is 1/3; the critic starts at its (perturbed) guess and must move towards it.
  EXPECT_LT(std::abs(final_out.values[0].item<double>() - 1.0 / 3),
            std::abs(initial.values[0].item<double>() - 1.0 / 3));
}

// A tiny policy (perturbation 1) after one update with `o` on `episodes`.
std::unique_ptr<agent::Policy> UpdatedTiny(const PpoOptions& o, const std::vector<protocol::Episode>& episodes,
                                           uint64_t shuffle_seed, PpoStats* stats) {
  auto policy = LoadTiny();
  Perturb(*policy, 1);
  PpoTrainer trainer(policy.get(), o);
  auto st = trainer.Update(episodes, shuffle_seed);
  EXPECT_TRUE(st.ok()) << st.status();
  if (st.ok()) *stats = *st;
  return policy;
}

std::vector<agent::Decision> DecisionsOf(const std::vector<PpoSample>& samples) {
  std::vector<agent::Decision> out;
  for (const auto& s : samples) out.push_back(agent::DecisionOf(*s.step));
  return out;
}

// The critic pre-fit: value-head-only epochs on the batch's returns before the policy epochs
// must leave the critic much closer to those returns than the joint loss alone does.
TEST_F(PpoTest, CriticPreFitBringsTheValuesCloserToTheReturns) {
  const auto episodes = SyntheticEpisodes(4, 5);
  const auto samples = BuildPpoSamples(episodes, 0.99, 0.99);
  auto value_error = [&](int fit_epochs, PpoStats* stats) {
    PpoOptions o;
    o.epochs = 1;
    o.minibatch_size = 5;
    o.learning_rate = 1e-4;
    o.value_fit_epochs = fit_epochs;
    o.value_fit_learning_rate = 3e-3;
    auto policy = UpdatedTiny(o, episodes, /*shuffle_seed=*/5, stats);
    auto out = policy->Score(DecisionsOf(samples));
    EXPECT_TRUE(out.ok()) << out.status();
    double sq = 0;
    for (size_t i = 0; i < samples.size(); ++i) {
      const double d = out->values[i].item<double>() - samples[i].ret;
      sq += d * d;
    }
    return sq / samples.size();
  };
  PpoStats plain, fitted;
  const double without = value_error(0, &plain);
  const double with = value_error(40, &fitted);
  EXPECT_EQ(plain.value_fit_loss, 0);
  EXPECT_GT(fitted.value_fit_loss, 0);
  EXPECT_TRUE(std::isfinite(fitted.value_fit_loss));
  EXPECT_LT(with, 0.5 * without) << "value MSE " << without << " -> " << with;
  // Both report the critic the actors had, which the pre-fit does not change.
  EXPECT_DOUBLE_EQ(plain.explained_variance, fitted.explained_variance);
}

// KL(pi || pi_init) summed over the samples' candidates, pi_init = a freshly loaded copy.
double KlToInitial(agent::Policy& policy, const std::vector<PpoSample>& samples) {
  auto initial = LoadTiny();
  Perturb(*initial, 1);
  const auto decisions = DecisionsOf(samples);
  auto now = policy.Score(decisions);
  auto ref = initial->Score(decisions);
  EXPECT_TRUE(now.ok() && ref.ok());
  auto mask = now->candidate_mask;
  auto lp = torch::where(mask, now->log_probs, torch::zeros_like(now->log_probs));
  auto lr = torch::where(mask, ref->log_probs, torch::zeros_like(ref->log_probs));
  return torch::where(mask, lp.exp() * (lp - lr), torch::zeros_like(lp)).sum().item<double>() / samples.size();
}

// The reference KL term holds an aggressive update near the policy the trainer started from.
TEST_F(PpoTest, ReferenceKlKeepsThePolicyNearItsInitialisation) {
  const auto episodes = SyntheticEpisodes(4, 5);
  const auto samples = BuildPpoSamples(episodes, 0.99, 0.99);
  auto run = [&](double coef, PpoStats* stats) {
    PpoOptions o;
    o.epochs = 4;
    o.minibatch_size = 5;
    o.learning_rate = 0.02;
    o.clip = 10;  // no clipping: only the KL term holds the policy back
    o.reference_kl_coef = coef;
    return KlToInitial(*UpdatedTiny(o, episodes, /*shuffle_seed=*/7, stats), samples);
  };
  PpoStats free_stats, held_stats;
  const double free_kl = run(0, &free_stats);
  const double held_kl = run(20, &held_stats);
  EXPECT_EQ(free_stats.reference_kl, 0);
  EXPECT_GT(held_stats.reference_kl, 0);
  EXPECT_GT(free_kl, 1e-3) << "the free update must move the policy for the comparison to mean anything";
  EXPECT_LT(held_kl, 0.5 * free_kl) << "KL to init " << free_kl << " (free) vs " << held_kl << " (held)";
}

int FreePort() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  addr.sin_port = 0;
  EXPECT_EQ(::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)), 0);
  socklen_t len = sizeof(addr);
  EXPECT_EQ(::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len), 0);
  ::close(fd);
  return ntohs(addr.sin_port);
}

TEST_F(PpoTest, CollectiveRejectsARankOutsideTheWorld) {
  EXPECT_EQ(Collective::Connect("127.0.0.1", FreePort(), 2, 2, 5).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST_F(PpoTest, CollectiveBackendNamesAndNcclWithoutAGpu) {
  EXPECT_EQ(*ParseCollectiveBackend("gloo"), CollectiveBackend::kGloo);
  EXPECT_EQ(*ParseCollectiveBackend("nccl"), CollectiveBackend::kNccl);
  EXPECT_THAT(std::string(ParseCollectiveBackend("mpi").status().message()),
              ::testing::HasSubstr("'mpi' is not one of: gloo, nccl"));
  EXPECT_TRUE(CollectiveBackendAvailable(CollectiveBackend::kGloo).ok());
  if (torch::cuda::is_available()) return;  // a GPU machine: NCCL is available there
  // No GPU here: NCCL is refused up front with the reason (CUDA build or not), not by c10d.
  const auto nccl = Collective::Connect("127.0.0.1", FreePort(), 0, 1, 5, CollectiveBackend::kNccl);
  EXPECT_EQ(nccl.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(nccl.status().message()), ::testing::HasSubstr("backend nccl needs"));
}

// One Gloo rank through the real c10d backend: the sum of one is the tensor itself.
TEST_F(PpoTest, OneGlooRankReducesAndBroadcasts) {
  auto c = Collective::Connect("127.0.0.1", FreePort(), 0, 1, 30, CollectiveBackend::kGloo);
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ((*c)->device(), torch::Device(torch::kCPU));
  torch::Tensor t = torch::arange(5, torch::kFloat32);
  (*c)->AllReduceSum(t);
  EXPECT_TRUE(torch::equal(t, torch::arange(5, torch::kFloat32)));
  EXPECT_EQ(*(*c)->BroadcastBytes("weights"), "weights");
}

// Each Gloo rank listens on the interface that reaches rank 0's store, found by the route there,
// not by resolving rank 0's name to one of its own addresses (which fails in another pod).
TEST_F(PpoTest, GlooRanksListenOnTheInterfaceTowardRankZero) {
  absl::StatusOr<std::string> loopback = LocalAddressToward("127.0.0.1", 50071);
  ASSERT_TRUE(loopback.ok()) << loopback.status();
  EXPECT_EQ(*loopback, "127.0.0.1");
  absl::StatusOr<std::string> lost = LocalAddressToward("no-such-learner.invalid", 50071);
  EXPECT_EQ(lost.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(std::string(lost.status().message()),
              ::testing::HasSubstr("cannot resolve 'no-such-learner.invalid' (rank 0's host)"));
}

// A rank whose peer goes away gets a Status (and the trainer's reduction an exception the
// learner turns into one), not an uncaught gloo::IoException that ends the process.
TEST_F(PpoTest, ARankWhosePeerStopsGetsAnErrorNamingTheLoss) {
  const int port = FreePort();
  absl::StatusOr<std::unique_ptr<Collective>> ranks[2];
  std::thread r1([&] { ranks[1] = Collective::Connect("127.0.0.1", port, 1, 2, /*timeout_s=*/10); });
  ranks[0] = Collective::Connect("127.0.0.1", port, 0, 2, /*timeout_s=*/10);
  r1.join();
  ASSERT_TRUE(ranks[0].ok()) << ranks[0].status();
  ASSERT_TRUE(ranks[1].ok()) << ranks[1].status();
  ranks[0]->reset();  // rank 0 stops: its store and its Gloo pairs close
  absl::StatusOr<std::string> batch = (*ranks[1])->BroadcastBytes("");
  EXPECT_EQ(batch.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(std::string(batch.status().message()), ::testing::HasSubstr("learner rank 1 of 2: lost the other ranks"));
  torch::Tensor t = torch::ones({2});
  EXPECT_THROW((*ranks[1])->AllReduceSum(t), CollectiveLostError);
}

// Issue acceptance criterion: R data-parallel ranks make the same update as one rank.
void ExpectTwoRanksMatchOne(const PpoOptions& o) {
  const auto episodes = SyntheticEpisodes(5, 3);
  constexpr uint64_t kSeed = 21;

  auto reference = LoadTiny();
  ASSERT_NE(reference, nullptr);
  Perturb(*reference, 4);
  PpoTrainer single(reference.get(), o);
  auto single_stats = single.Update(episodes, kSeed);
  ASSERT_TRUE(single_stats.ok()) << single_stats.status();
  ASSERT_EQ(single_stats->minibatches, 6);

  std::unique_ptr<agent::Policy> policies[2] = {LoadTiny(), LoadTiny()};
  for (auto& p : policies) {
    ASSERT_NE(p, nullptr);
    Perturb(*p, 4);
  }
  const int port = FreePort();
  absl::Status status[2];
  std::vector<torch::Tensor> after[2];
  std::string broadcast[2];
  PpoStats rank_stats[2];
  float reduced[2] = {0, 0};
  auto rank_main = [&](int rank) {
    torch::set_num_threads(1);
    auto c = Collective::Connect("127.0.0.1", port, rank, 2, /*timeout_s=*/30);
    if (!c.ok()) {
      status[rank] = c.status();
      return;
    }
    Collective* coll = c->get();
    // The plumbing the learner uses besides the gradient sum.
    broadcast[rank] = coll->BroadcastBytes(rank == 0 ? std::string("batch\0bytes", 11) : std::string("ignored")).value();
    auto t = torch::full({3}, static_cast<float>(rank + 1));
    coll->AllReduceSum(t);
    reduced[rank] = t[2].item<float>();

    PpoTrainer trainer(policies[rank].get(), o, rank, 2, [coll](torch::Tensor& g) { coll->AllReduceSum(g); });
    auto stats = trainer.Update(episodes, kSeed);
    if (!stats.ok()) {
      status[rank] = stats.status();
      return;
    }
    rank_stats[rank] = *stats;
    after[rank] = Snapshot(trainer.parameters());
  };
  std::thread r1(rank_main, 1);
  rank_main(0);
  r1.join();
  for (int r = 0; r < 2; ++r) ASSERT_TRUE(status[r].ok()) << "rank " << r << ": " << status[r];
  for (int r = 0; r < 2; ++r) {
    EXPECT_EQ(broadcast[r], std::string("batch\0bytes", 11));
    EXPECT_EQ(reduced[r], 3.0f);
  }

  const auto& want = single.parameters();
  ASSERT_EQ(after[0].size(), want.size());
  ASSERT_EQ(after[1].size(), want.size());
  double max_diff = 0, max_moved = 0;
  auto initial = LoadTiny();
  Perturb(*initial, 4);
  const auto start = Snapshot(PpoTrainer(initial.get(), o).parameters());
  for (size_t i = 0; i < want.size(); ++i) {
    for (int r = 0; r < 2; ++r) max_diff = std::max(max_diff, (after[r][i] - want[i]).abs().max().item<double>());
    max_moved = std::max(max_moved, (want[i] - start[i]).abs().max().item<double>());
  }
  std::printf("[ 2 ranks ] max |param(2 ranks) - param(1 rank)| = %.3g over %zu tensors (update moved params up to %.3g)\n",
              max_diff, want.size(), max_moved);
  EXPECT_LE(max_diff, 1e-5);
  EXPECT_GT(max_moved, 1e-5) << "the update must move the parameters for the comparison to mean anything";

  // The learner logs rank 0's stats: they must describe the whole batch, not rank 0's share.
  for (int r = 0; r < 2; ++r) {
    SCOPED_TRACE(r);
    const PpoStats& s = rank_stats[r];
    EXPECT_EQ(s.minibatches, 6);
    EXPECT_EQ(s.samples, 15);
    EXPECT_NEAR(s.policy_loss, single_stats->policy_loss, 1e-5);
    EXPECT_NEAR(s.value_loss, single_stats->value_loss, 1e-5);
    EXPECT_NEAR(s.entropy, single_stats->entropy, 1e-5);
    EXPECT_NEAR(s.approx_kl, single_stats->approx_kl, 1e-6);
    EXPECT_NEAR(s.clip_fraction, single_stats->clip_fraction, 1e-6);
    EXPECT_NEAR(s.grad_norm, single_stats->grad_norm, 1e-5);
    EXPECT_NEAR(s.value_fit_loss, single_stats->value_fit_loss, 1e-6);
    EXPECT_NEAR(s.reference_kl, single_stats->reference_kl, 1e-6);
  }
}

PpoOptions TwoRankOptions() {
  PpoOptions o;
  o.epochs = 2;
  o.minibatch_size = 7;  // 15 samples: 7, 7, 1, so the shares are uneven and rank 1 once gets none
  o.learning_rate = 1e-4;
  return o;
}

TEST_F(PpoTest, TwoRanksMakeTheSameUpdateAsOne) { ExpectTwoRanksMatchOne(TwoRankOptions()); }

// The pre-fit's features come from each rank's share and are summed: every rank must fit the
// same critic as one rank does.
TEST_F(PpoTest, TwoRanksMakeTheSameUpdateAsOneWithPreFitKlStopAndReferenceKl) {
  PpoOptions o = TwoRankOptions();
  o.value_fit_epochs = 3;
  o.target_kl = 1.0;
  o.reference_kl_coef = 0.5;
  ExpectTwoRanksMatchOne(o);
}

}  // namespace
}  // namespace viper::learner
