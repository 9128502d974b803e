// Plays one episode with the greedy policy reading the captioner's descriptions and explains
// every decision: action -> words (IG through the policy), key concepts -> pixels (IG through the
// captioner), masks and boxes (explain/localisation.h), the baseline image gradient of the
// action, and a perception / reasoning verdict against the expert and the renderer's truth.
#pragma once

#include <functional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "agent/policy.h"
#include "captioner_service/florence/florence_captioner.h"
#include "env/env_options.h"
#include "env/game.h"
#include "env/renderer.h"
#include "explain/localisation/explanation.h"
#include "explain/localisation/localisation.h"
#include "models/attribution/integrated_gradients.h"
#include "nlohmann/json.hpp"

namespace viper::explain {

struct ExplainOptions {
  models::IgOptions ig;  // 50 Gauss-Legendre steps by default (METHOD.md)
  int key_concepts = 2;  // concepts localised per step (the strongest object mentions)
  // When set: localise this concept (a caption phrase, e.g. "apple") at every step whose caption
  // has it, instead of the strongest mentions; an episode where no caption has it is an error.
  std::string concept_phrase;
  bool baseline = true;  // also the image gradient of the action without the text step
  captioner_service::CaptionSettings caption;
  LocaliseOptions localise;
  env::EnvOptions env;  // image size, episode cap, data version
  int max_steps = 0;    // 0 = the episode cap
  std::function<void(const std::string&)> progress;
};

class Explainer {
 public:
  // Not owning; both must outlive the explainer.
  Explainer(const agent::Policy* policy, captioner_service::FlorenceCaptioner* captioner,
            ExplainOptions options);

  // Errors: a game index outside the split (naming the range), model failures.
  absl::StatusOr<ExplainedEpisode> Explain(env::Split split, int game_index);

 private:
  absl::Status ExplainConcepts(const env::Frame& frame, const agent::Decision& decision, int chosen,
                               ExplainedStep* step);

  const agent::Policy* policy_;
  captioner_service::FlorenceCaptioner* captioner_;
  ExplainOptions options_;
};

// Localisation and attribution quality over explained episodes (`viper explain --eval`): for
// concepts that are visible objects, pointing-game accuracy and mean IoU of the text path and of
// the baseline, completeness gaps, and the verdict counts.
struct ExplainScores {
  int episodes = 0, steps = 0, wins = 0;
  int concepts = 0, visible_concepts = 0;
  double pointing = 0, iou = 0;                    // text path (mean over visible concepts)
  double baseline_pointing = 0, baseline_iou = 0;  // baseline on the same concepts
  // |completeness gap| / |F(x) - F(x')|: max, mean, median, and the share of attributions <= 1 %.
  double max_words_relative_gap = 0, mean_words_relative_gap = 0, median_words_relative_gap = 0,
         words_within_1pct = 0;
  double max_pixels_relative_gap = 0, mean_pixels_relative_gap = 0, median_pixels_relative_gap = 0,
         pixels_within_1pct = 0;
  int perception_errors = 0, reasoning_errors = 0;
  nlohmann::json ToJson() const;
};
ExplainScores ScoreExplanations(const std::vector<ExplainedEpisode>& episodes);

}  // namespace viper::explain
