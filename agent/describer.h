// What the policy reads as "Current Observation": a caption of the frame (in-process captioner
// or the captioning service), or, for the text-oracle baseline, the environment's own text.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "captioner_service/caption_client.h"
#include "captioner_service/captioner.h"
#include "env/env_observation.h"

namespace viper::agent {

class Describer {
 public:
  virtual ~Describer() = default;
  // One description per observation, in order; all frames go out in one captioning call.
  virtual absl::StatusOr<std::vector<std::string>> Describe(
      const std::vector<const env::EnvObservation*>& observations) = 0;
  virtual bool needs_frames() const = 0;
  virtual std::string name() const = 0;
};

// Not owning; the captioner must outlive the describer.
std::unique_ptr<Describer> MakeCaptionerDescriber(captioner_service::Captioner* captioner, captioner_service::CaptionSettings settings);
std::unique_ptr<Describer> MakeServiceDescriber(captioner_service::CaptionClient* client, captioner_service::CaptionSettings settings);
// The environment's text observation (welcome text after a reset, feedback after a step).
std::unique_ptr<Describer> MakeTextOracleDescriber();
// The renderer's ground-truth description of the frame (a perfect captioner).
std::unique_ptr<Describer> MakeGroundTruthDescriber();

// Frame of an observation as the captioner takes it (copies the bytes).
absl::StatusOr<captioner_service::Image> FrameImage(const env::EnvObservation& observation);

}  // namespace viper::agent
