#include "learner/demonstrations.h"

#include <algorithm>
#include <filesystem>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "agent/prompt.h"
#include "captioner_service/image_input.h"
#include "common/file_io.h"
#include "common/hash.h"
#include "common/status_macros.h"
#include "nlohmann/json.hpp"

namespace viper::learner {

namespace fs = std::filesystem;

absl::StatusOr<Perception> ParsePerception(absl::string_view name) {
  if (name == "caption") return Perception::kCaption;
  if (name == "text_oracle") return Perception::kTextOracle;
  if (name == "ground_truth") return Perception::kGroundTruth;
  return absl::InvalidArgumentError(absl::StrCat(
      "unknown perception \"", name, "\" (expected caption, text_oracle or ground_truth)"));
}

const char* PerceptionName(Perception p) {
  switch (p) {
    case Perception::kCaption:
      return "caption";
    case Perception::kTextOracle:
      return "text_oracle";
    case Perception::kGroundTruth:
      return "ground_truth";
  }
  return "?";
}

namespace {

absl::StatusOr<nlohmann::json> ReadJson(const std::string& path) {
  VIPER_ASSIGN_OR_RETURN(std::string text, ReadTextFile(path));
  nlohmann::json j = nlohmann::json::parse(text, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) return absl::InvalidArgumentError(absl::StrCat(path, ": not valid JSON"));
  return j;
}

// Captions of every frame key ("train_0003/frame_001.png"), from captions.json when it was made by
// the same model for the same frame bytes (a rewritten demonstrations folder reuses the keys),
// else computed and stored.
absl::Status FillCaptions(const DemonstrationOptions& o, const std::vector<std::string>& keys,
                          std::map<std::string, std::string>* captions, int* computed) {
  if (o.captioner == nullptr)
    return absl::InvalidArgumentError("perception caption needs a captioner");
  const std::string path = (fs::path(o.demos_dir) / "captions.json").string();
  const std::string model_id = o.captioner->model_id();
  // Cached captions of this model, with the hash of the frame each was made from.
  std::map<std::string, std::pair<std::string, std::string>> cached;  // key -> (frame hash, caption)
  if (fs::exists(path)) {
    VIPER_ASSIGN_OR_RETURN(nlohmann::json j, ReadJson(path));
    if (j.value("model_id", "") == model_id && j.contains("captions") && j["captions"].is_object() &&
        j.contains("frames") && j["frames"].is_object()) {
      const nlohmann::json& frames = j["frames"];
      for (auto it = j["captions"].begin(); it != j["captions"].end(); ++it) {
        if (it.value().is_string() && frames.contains(it.key()) && frames[it.key()].is_string()) {
          cached[it.key()] = {frames[it.key()].get<std::string>(), it.value().get<std::string>()};
        }
      }
    }
  }
  // Every frame is read and hashed; only those without a caption for the same bytes keep their
  // bytes, to be decoded and captioned.
  std::map<std::string, std::string> frame_hash, missing_bytes;
  std::vector<std::string> missing;
  for (const auto& k : keys) {
    VIPER_ASSIGN_OR_RETURN(std::string bytes, ReadTextFile((fs::path(o.demos_dir) / k).string()));
    const std::string& hash = frame_hash[k] = Sha256Hex(bytes);
    auto c = cached.find(k);
    if (c != cached.end() && c->second.first == hash) {
      (*captions)[k] = c->second.second;
    } else {
      missing.push_back(k);
      missing_bytes[k] = std::move(bytes);
    }
  }
  for (size_t i = 0; i < missing.size(); i += o.caption_batch) {
    std::vector<captioner_service::Image> images;
    const size_t end = std::min(missing.size(), i + o.caption_batch);
    for (size_t k = i; k < end; ++k) {
      VIPER_ASSIGN_OR_RETURN(auto img, captioner_service::DecodeEncodedImage(missing_bytes[missing[k]], captioner_service::ImageLimits{},
                                                                     (fs::path(o.demos_dir) / missing[k]).string()));
      images.push_back(std::move(img));
    }
    std::vector<const captioner_service::Image*> ptrs;
    for (const auto& im : images) ptrs.push_back(&im);
    VIPER_ASSIGN_OR_RETURN(auto texts, o.captioner->Caption(ptrs, o.caption_settings));
    for (size_t k = i; k < end; ++k) (*captions)[missing[k]] = texts[k - i];
    *computed += static_cast<int>(end - i);
    if (o.progress && (i / o.caption_batch) % 20 == 0) {
      o.progress(absl::StrFormat("bc: captioned %d/%d demonstration frames", end, missing.size()));
    }
  }
  if (!missing.empty()) {
    nlohmann::json j = {{"model_id", model_id}, {"captions", *captions}, {"frames", frame_hash}};
    VIPER_RETURN_IF_ERROR(WriteFileAtomically(path, j.dump(1)));
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<Demonstrations> LoadDemonstrations(const DemonstrationOptions& o) {
  const std::string manifest_path = (fs::path(o.demos_dir) / "manifest.json").string();
  VIPER_ASSIGN_OR_RETURN(nlohmann::json manifest, ReadJson(manifest_path));
  if (!manifest.contains("episodes") || !manifest["episodes"].is_array()) {
    return absl::InvalidArgumentError(absl::StrCat(manifest_path, ": no \"episodes\" list"));
  }
  struct Raw {
    nlohmann::json episode;
    std::string dir;
  };
  std::vector<Raw> raws;
  std::vector<std::string> frame_keys;
  for (const auto& e : manifest["episodes"]) {
    if (!e.value("won", false)) continue;
    const std::string dir = e.value("dir", "");
    const std::string path = (fs::path(o.demos_dir) / dir / "episode.json").string();
    VIPER_ASSIGN_OR_RETURN(nlohmann::json ep, ReadJson(path));
    if (!ep.contains("steps") || !ep["steps"].is_array()) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": no \"steps\" list"));
    }
    for (const auto& s : ep["steps"]) frame_keys.push_back(dir + "/" + s.value("frame", ""));
    raws.push_back({std::move(ep), dir});
  }
  Demonstrations out;
  std::map<std::string, std::string> captions;
  if (o.perception == Perception::kCaption) {
    VIPER_RETURN_IF_ERROR(FillCaptions(o, frame_keys, &captions, &out.captioned_frames));
  }
  for (const Raw& r : raws) {
    const std::string goal = r.episode.value("goal", "");
    const std::string task = r.episode.value("task_type", "");
    std::vector<std::string> history;
    for (const auto& s : r.episode["steps"]) {
      const std::string action = s.value("action", "");
      std::vector<std::string> admissible = s.value("admissible", std::vector<std::string>());
      const auto it = std::find(admissible.begin(), admissible.end(), action);
      const bool skip = o.drop_look_inventory && (action == "look" || action == "inventory");
      if (it != admissible.end() && !skip) {
        protocol::StepRecord rec;
        rec.goal = goal;
        switch (o.perception) {
          case Perception::kCaption:
            rec.description = captions[r.dir + "/" + s.value("frame", "")];
            break;
          case Perception::kTextOracle:
            rec.description = s.value("observation", "");
            break;
          case Perception::kGroundTruth:
            rec.description = s.value("description", "");
            break;
        }
        rec.past_actions = agent::RecentActions(history);
        rec.candidates = std::move(admissible);
        rec.chosen = static_cast<int32_t>(it - rec.candidates.begin());
        rec.done = s.value("done", false);
        rec.reward = s.value("reward", 0.0f);
        out.steps.push_back(std::move(rec));
        out.task_types.push_back(task);
      }
      history.push_back(action);
    }
    ++out.episodes;
  }
  if (out.steps.empty())
    return absl::InvalidArgumentError(
        absl::StrCat(o.demos_dir, ": no successful demonstration steps"));
  return out;
}

}  // namespace viper::learner
