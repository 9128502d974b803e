// The VIPER policy: a causal LM (tiny Llama here, Mistral-7B / Llama-3.2-1B from a checkpoint
// folder) with LoRA and a value head, scoring the admissible actions of the METHOD.md prompt.
// The same Load path serves the embedded tiny model and real checkpoints.
#pragma once

#include <memory>
#include <string>
#include <utility>
#include <vector>

#include <torch/torch.h>

#include "absl/status/statusor.h"
#include "models/lm/action_scorer.h"
#include "models/lm/llama.h"
#include "models/lm/lora.h"
#include "models/tokenizers/tokenizer.h"
#include "models/lm/value_head.h"

namespace viper::agent {

struct PolicyOptions {
  models::ScoreNormalisation normalisation = models::ScoreNormalisation::kTokenMean;
  // pi = softmax(scores / temperature); see ActionScorer. 1 = the paper's policy.
  double temperature = 1.0;
  models::LoraOptions lora;  // for a fresh adapter; a loaded one brings its own
  int value_head_width = 1024;
  uint64_t seed = 1;  // LoRA A and value-head initialisation
  torch::Device device = torch::kCPU;
  torch::ScalarType dtype = torch::kFloat32;
};

// One decision to score: the prompt's parts and the admissible actions.
struct Decision {
  std::string goal;
  std::string description;
  std::vector<std::string> past_actions;  // full history is fine: the last 5 are used
  std::vector<std::string> candidates;
};

class Policy {
 public:
  // `base_dir`: a Hugging Face folder (config.json, model.safetensors or shards, tokenizer.json or
  // tokenizer.model). `adapter_dir` (may be empty): a PEFT adapter folder, optionally with
  // value_head.safetensors; without it a fresh adapter (B = 0) and value head are made.
  static absl::StatusOr<std::unique_ptr<Policy>> Load(const std::string& base_dir,
                                                      const std::string& adapter_dir,
                                                      const PolicyOptions& options = {});

  // Scores every candidate of every decision (shared-prefix scoring, one pass).
  absl::StatusOr<models::ScoringOutput> Score(const std::vector<Decision>& decisions) const;
  // The token ids Score uses, for attributions and tests.
  absl::StatusOr<models::ScoringRequest> Tokenise(const Decision& decision) const;

  // adapter_config.json + adapter_model.safetensors + value_head.safetensors.
  absl::Status SaveAdapter(const std::string& dir) const;
  absl::Status LoadAdapter(const std::string& dir);
  // config.json + model.safetensors + the tokenizer file: the (possibly trained) base.
  absl::Status SaveBase(const std::string& dir) const;

  // LoRA tensors under their PEFT names and value-head tensors as "value_head.<name>": what the
  // learner trains and broadcasts. Handles share storage with the model.
  std::vector<std::pair<std::string, torch::Tensor>> NamedTrainable() const;
  // Copies tensors in by name (every name must exist, shapes must match); between steps only.
  absl::Status AssignWeights(const std::vector<std::pair<std::string, torch::Tensor>>& tensors);

  // LoRA + value head, plus every base weight when `include_base` (for the embedded random base,
  // which has no pretraining to preserve).
  std::vector<torch::Tensor> Parameters(bool include_base) const;
  void SetBaseTrainable(bool trainable);
  void SetTraining(bool training);

  models::LlamaModelImpl& model() const { return *model_; }
  const models::Tokenizer& tokenizer() const { return *tokenizer_; }
  models::ValueHead value_head() const { return value_head_; }
  const models::ActionScorer& scorer() const { return *scorer_; }
  // Whether candidates are tokenised with a leading space (false for SentencePiece).
  bool leading_space() const { return leading_space_; }
  const std::string& base_dir() const { return base_dir_; }

 private:
  Policy() = default;

  std::string base_dir_;
  std::string tokenizer_file_;
  std::shared_ptr<models::LlamaModelImpl> model_;
  std::unique_ptr<models::Tokenizer> tokenizer_;
  models::ValueHead value_head_{nullptr};
  std::unique_ptr<models::ActionScorer> scorer_;
  bool leading_space_ = true;  // false for SentencePiece, whose dummy prefix already adds it
};

// A policy from a checkpoint folder: the folder holds the adapter (+ value head) and either the
// base itself (config.json: the embedded tiny base after BC) or names it in adapter_config.json's
// base_model_name_or_path. `base_override` (may be empty) replaces that base folder.
absl::StatusOr<std::unique_ptr<Policy>> LoadPolicyCheckpoint(const std::string& dir, const std::string& base_override,
                                                             const PolicyOptions& options = {});

}  // namespace viper::agent
