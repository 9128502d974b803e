// Tiny policies for the agent and learner tests: a 1-layer, hidden-32 Llama with a WordLevel
// vocabulary made of the test texts, written once per process into a TempDir folder.
#pragma once

#include <unistd.h>

#include <filesystem>
#include <set>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <torch/torch.h>

#include "absl/strings/str_cat.h"
#include "agent/policy.h"
#include "agent/tiny_policy.h"
#include "protocol/episode.h"

namespace viper::agent::testing {

inline const std::vector<std::string>& TinyTexts() {
  static const std::vector<std::string> texts = {
      "Goal: Current Observation: Past Actions: none, Next Action:",
      "put a clean apple in fridge",
      "You see a countertop 1, a fridge 1, an apple 1 and a pot 1.",
      "You arrive at countertop 1. On the countertop 1, you see an apple 1.",
      "go to countertop 1", "go to fridge 1", "take apple 1 from countertop 1",
      "put pot 1 in/on countertop 1.", "open fridge 1", "look", "inventory",
      "clean apple 1 with sinkbasin 1", "examine apple 1", "1 2 3 4 5 6 7 8 9"};
  return texts;
}

inline std::vector<std::string> TinyWords() {
  std::set<std::string> words;
  for (const auto& t : TinyTexts()) for (auto& w : WordPieces(t)) words.insert(w);
  return {words.begin(), words.end()};
}

inline TinyPolicyShape TinyShape() {
  TinyPolicyShape s;
  s.hidden_size = 32;
  s.num_layers = 1;
  s.num_heads = 2;
  s.num_kv_heads = 1;
  s.intermediate_size = 64;
  return s;
}

// Small LoRA without dropout (dropout would make scores depend on the training flag).
inline PolicyOptions TinyOptions(uint64_t seed = 5) {
  PolicyOptions o;
  o.lora.r = 4;
  o.lora.alpha = 8;
  o.lora.dropout = 0.0;
  o.value_head_width = 16;
  o.seed = seed;
  return o;
}

inline std::string TestDir(const std::string& name) {
  const std::string dir = absl::StrCat(::testing::TempDir(), "/viper_agent_", name, "_", ::getpid());
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir;
}

// The base folder; created on first use (same words, shape and seed every time).
inline const std::string& TinyBaseDir() {
  static const std::string dir = [] {
    const std::string d = TestDir("tiny_base");
    const absl::Status s = CreateTinyPolicy(d, TinyWords(), TinyShape(), /*seed=*/11);
    EXPECT_TRUE(s.ok()) << s;
    return d;
  }();
  return dir;
}

inline std::unique_ptr<Policy> LoadTiny(uint64_t seed = 5) {
  auto p = Policy::Load(TinyBaseDir(), "", TinyOptions(seed));
  EXPECT_TRUE(p.ok()) << p.status();
  return p.ok() ? std::move(*p) : nullptr;
}

// Gives every trainable tensor (LoRA B starts at 0) random values so the adapter matters.
inline void Perturb(Policy& p, uint64_t seed) {
  auto gen = at::detail::createCPUGenerator(seed);
  torch::NoGradGuard ng;
  for (auto& [name, t] : p.NamedTrainable()) t.copy_(at::normal(0.0, 0.1, t.sizes(), gen));
}

inline Decision SampleDecision(int variant = 0) {
  Decision d;
  d.goal = "put a clean apple in fridge";
  d.description = variant == 0 ? "You see a countertop 1, a fridge 1, an apple 1 and a pot 1."
                               : "You arrive at countertop 1. On the countertop 1, you see an apple 1.";
  if (variant > 0) d.past_actions = {"go to countertop 1"};
  d.candidates = {"go to countertop 1", "take apple 1 from countertop 1", "look"};
  if (variant > 0) d.candidates.push_back("open fridge 1");
  return d;
}

inline float MaxAbsDiff(const torch::Tensor& a, const torch::Tensor& b) {
  // -inf padding entries compare equal only via isinf masks; callers pass finite tensors.
  return (a - b).abs().max().item<float>();
}

// Synthetic episodes from the tiny vocabulary: varied candidates, rewards and behaviour values.
inline std::vector<protocol::Episode> SyntheticEpisodes(int n, int steps_each) {
  const std::vector<std::string> pool = {"go to countertop 1", "go to fridge 1", "take apple 1 from countertop 1",
                                         "open fridge 1", "look", "inventory", "examine apple 1",
                                         "clean apple 1 with sinkbasin 1"};
  std::vector<protocol::Episode> out;
  for (int e = 0; e < n; ++e) {
    protocol::Episode ep;
    ep.id = {"synthetic", 0, static_cast<uint64_t>(e)};
    ep.task_type = "pick_and_place_simple";
    ep.won = e % 2 == 0;
    std::vector<std::string> history;
    for (int i = 0; i < steps_each; ++i) {
      protocol::StepRecord s;
      s.goal = "put a clean apple in fridge";
      s.description = (i + e) % 2 ? TinyTexts()[2] : TinyTexts()[3];
      s.past_actions = history.size() > 5 ? std::vector<std::string>(history.end() - 5, history.end()) : history;
      const int k = 2 + (e + i) % 4;
      for (int c = 0; c < k; ++c) s.candidates.push_back(pool[(e * 3 + i + c) % pool.size()]);
      s.chosen = (e + 2 * i) % k;
      s.behaviour_logp = -std::log(static_cast<float>(k)) + 0.05f * static_cast<float>((e + i) % 3 - 1);
      s.value = 0.1f * static_cast<float>((e + i) % 5) - 0.2f;
      s.done = i + 1 == steps_each;
      s.reward = s.done && ep.won ? 1.0f : 0.0f;
      history.push_back(s.candidates[s.chosen]);
      ep.steps.push_back(std::move(s));
    }
    out.push_back(std::move(ep));
  }
  return out;
}

}  // namespace viper::agent::testing
