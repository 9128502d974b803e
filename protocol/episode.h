// Plain C++ types of what actors and learner exchange: finished episodes with their identity, and
// versioned LoRA weight sets. Torch-free and proto-free, so the training code and the gRPC layer
// meet here (learner/episode_codec converts to and from proto/learner.proto).
#pragma once

#include <cstdint>
#include <string>
#include <tuple>
#include <vector>

namespace viper::protocol {

// Who sent an episode. An actor process picks a new `incarnation` each time it starts (so its
// sequence numbers can restart at 0); `seq` counts that incarnation's episodes from 0.
struct EpisodeId {
  std::string actor_id;
  uint64_t incarnation = 0;
  uint64_t seq = 0;

  friend bool operator==(const EpisodeId& a, const EpisodeId& b) {
    return std::tie(a.actor_id, a.incarnation, a.seq) == std::tie(b.actor_id, b.incarnation, b.seq);
  }
  friend bool operator<(const EpisodeId& a, const EpisodeId& b) {
    return std::tie(a.actor_id, a.incarnation, a.seq) < std::tie(b.actor_id, b.incarnation, b.seq);
  }
};

// One decision. `description` is the caption of the frame (or, for the text-oracle agent, the
// environment's own text observation).
struct StepRecord {
  std::string goal;
  std::string description;
  std::vector<std::string> past_actions;  // at most 5, oldest first
  std::vector<std::string> candidates;    // the admissible actions offered to the policy
  int32_t chosen = 0;                     // index into candidates
  float behaviour_logp = 0;               // log pi_old(chosen) when it was chosen
  float value = 0;                        // V(s) from the acting policy
  float reward = 0;
  bool done = false;                      // episode ended after this step (won or capped)
};

struct Episode {
  EpisodeId id;
  int64_t policy_version = 0;  // the LoRA version that acted
  std::string task_type;       // env::TaskTypeName, e.g. "pick_and_place_simple"
  std::string game;            // game name, for logs
  bool won = false;
  std::vector<StepRecord> steps;
};

// One tensor of a weight set, little-endian raw bytes as in safetensors ("F32", "BF16", "F16").
struct WeightTensor {
  std::string name;  // PEFT key, e.g. base_model.model.model.layers.0.self_attn.q_proj.lora_A.weight
  std::string dtype;
  std::vector<int64_t> shape;
  std::string bytes;
};

// A complete LoRA (+ value head) version as the learner publishes it.
struct WeightSet {
  int64_t version = 0;
  int64_t oldest_usable_version = 0;  // episodes of older versions are of no use to the learner
  std::vector<WeightTensor> tensors;
};

}  // namespace viper::protocol
