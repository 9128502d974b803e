// Behavioural-cloning data: the expert's demonstrations as written by `viper expert --out`, each
// step turned into a decision (goal, description, past actions, admissible actions, expert's
// choice). Captions are computed once per frame and stored with the dataset (captions.json), so
// every later BC run reads them instead of running the captioner again.
#pragma once

#include <functional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "captioner_service/captioner.h"
#include "protocol/episode.h"

namespace viper::learner {

enum class Perception { kCaption, kTextOracle, kGroundTruth };
absl::StatusOr<Perception> ParsePerception(
    absl::string_view name);  // caption, text_oracle, ground_truth
const char* PerceptionName(Perception p);

struct DemonstrationOptions {
  std::string demos_dir;
  Perception perception = Perception::kCaption;
  captioner_service::Captioner* captioner = nullptr;  // for kCaption when captions.json lacks this model
  captioner_service::CaptionSettings caption_settings;
  int caption_batch = 16;
  bool drop_look_inventory = true;  // as the authors' code does
  std::function<void(const std::string&)> progress;
};

struct Demonstrations {
  std::vector<protocol::StepRecord> steps;    // successful episodes only; chosen = the expert's action
  std::vector<std::string> task_types;  // per step
  int episodes = 0;
  int captioned_frames = 0;  // frames the captioner ran on in this call (0 when cached)
};

absl::StatusOr<Demonstrations> LoadDemonstrations(const DemonstrationOptions& options);

}  // namespace viper::learner
