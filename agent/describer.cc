#include "agent/describer.h"

#include "absl/strings/str_cat.h"
#include "common/status_macros.h"

namespace viper::agent {

absl::StatusOr<captioner_service::Image> FrameImage(const env::EnvObservation& o) {
  if (!o.frame.has_value()) {
    return absl::FailedPreconditionError(absl::StrCat("slot ", o.slot, " has no frame: rendering is off"));
  }
  return captioner_service::Image{o.frame->width, o.frame->height, o.frame->rgb};
}

namespace {

class FrameCaptionDescriber : public Describer {
 public:
  using CaptionFn = std::function<absl::StatusOr<std::vector<std::string>>(const std::vector<captioner_service::Image>&)>;
  FrameCaptionDescriber(std::string name, CaptionFn fn) : name_(std::move(name)), fn_(std::move(fn)) {}

  absl::StatusOr<std::vector<std::string>> Describe(const std::vector<const env::EnvObservation*>& obs) override {
    std::vector<captioner_service::Image> images;
    images.reserve(obs.size());
    for (const auto* o : obs) {
      VIPER_ASSIGN_OR_RETURN(auto image, FrameImage(*o));
      images.push_back(std::move(image));
    }
    if (images.empty()) return std::vector<std::string>();
    return fn_(images);
  }
  bool needs_frames() const override { return true; }
  std::string name() const override { return name_; }

 private:
  std::string name_;
  CaptionFn fn_;
};

class TextDescriber : public Describer {
 public:
  explicit TextDescriber(bool ground_truth) : ground_truth_(ground_truth) {}
  absl::StatusOr<std::vector<std::string>> Describe(const std::vector<const env::EnvObservation*>& obs) override {
    std::vector<std::string> out;
    for (const auto* o : obs) {
      if (!ground_truth_) {
        out.push_back(o->text);
      } else if (o->frame.has_value()) {
        out.push_back(o->frame->description);
      } else {
        return absl::FailedPreconditionError("ground-truth descriptions need rendering on");
      }
    }
    return out;
  }
  bool needs_frames() const override { return ground_truth_; }
  std::string name() const override { return ground_truth_ ? "ground_truth" : "text_oracle"; }

 private:
  bool ground_truth_;
};

}  // namespace

std::unique_ptr<Describer> MakeCaptionerDescriber(captioner_service::Captioner* c, captioner_service::CaptionSettings settings) {
  return std::make_unique<FrameCaptionDescriber>(
      "captioner", [c, settings](const std::vector<captioner_service::Image>& images) {
        std::vector<const captioner_service::Image*> ptrs;
        for (const auto& i : images) ptrs.push_back(&i);
        return c->Caption(ptrs, settings);
      });
}

std::unique_ptr<Describer> MakeServiceDescriber(captioner_service::CaptionClient* client, captioner_service::CaptionSettings settings) {
  return std::make_unique<FrameCaptionDescriber>(
      "caption_service",
      [client, settings](const std::vector<captioner_service::Image>& images) -> absl::StatusOr<std::vector<std::string>> {
        VIPER_ASSIGN_OR_RETURN(auto results, client->Caption(images, settings));
        std::vector<std::string> out;
        for (auto& r : results) out.push_back(std::move(r.text));
        return out;
      });
}

std::unique_ptr<Describer> MakeTextOracleDescriber() { return std::make_unique<TextDescriber>(false); }
std::unique_ptr<Describer> MakeGroundTruthDescriber() { return std::make_unique<TextDescriber>(true); }

}  // namespace viper::agent
