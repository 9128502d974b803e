// Small valid episodes and weight sets for the protocol tests.
#pragma once

#include <cstdint>
#include <random>
#include <string>
#include <utility>

#include "absl/strings/str_cat.h"
#include "protocol/episode.h"

namespace viper::protocol::testing {

inline Episode MakeEpisode(const std::string& actor, uint64_t incarnation, uint64_t seq,
                           int num_steps = 3) {
  Episode e;
  e.id = EpisodeId{actor, incarnation, seq};
  e.policy_version = 2;
  e.task_type = "pick_and_place_simple";
  e.game = "kitchen-1/pick_and_place_simple-apple";
  e.won = true;
  for (int i = 0; i < num_steps; ++i) {
    StepRecord s;
    s.goal = "put a clean apple in fridge";
    s.description = absl::StrCat("You see a countertop 1 and an apple ", seq, ".", i);
    if (i > 0) s.past_actions.push_back("go to countertop 1");
    s.candidates = {"go to countertop 1", "take apple 1 from countertop 1", "look"};
    s.chosen = i % 3;
    s.behaviour_logp = -0.5f - 0.1f * static_cast<float>(i);
    s.value = 0.25f;
    s.reward = i + 1 == num_steps ? 1.0f : 0.0f;
    s.done = i + 1 == num_steps;
    e.steps.push_back(std::move(s));
  }
  return e;
}

inline std::string RandomBytes(size_t n, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::string out(n, '\0');
  for (char& c : out) c = static_cast<char>(rng() & 0xff);
  return out;
}

inline WeightSet MakeWeightSet(int64_t version, size_t big_bytes = 4096) {
  WeightSet set;
  set.version = version;
  // F32 [rows, 4]: big_bytes must be a multiple of 16.
  set.tensors.push_back(WeightTensor{"base_model.model.layers.0.q_proj.lora_A.weight",
                                     "F32",
                                     {static_cast<int64_t>(big_bytes / 16), 4},
                                     RandomBytes(big_bytes, version)});
  set.tensors.push_back(WeightTensor{"value_head.bias", "F32", {1}, RandomBytes(4, version + 7)});
  return set;
}

}  // namespace viper::protocol::testing
