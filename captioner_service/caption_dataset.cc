#include "captioner_service/caption_dataset.h"

#include <algorithm>
#include <map>

#include "absl/container/flat_hash_set.h"
#include "common/hash.h"
#include "common/random.h"
#include "env/catalog.h"
#include "env/household_env.h"
#include "env/renderer.h"
#include "env/rollout.h"

namespace viper::captioner {

namespace {

void AddFrame(const env::Frame& frame, int grid, absl::flat_hash_set<std::string>* seen,
              std::vector<CaptionExample>* out) {
  const size_t bytes = frame.rgb.total() * frame.rgb.elemSize();
  const std::string hash = Sha256Hex(frame.rgb.data, bytes);
  if (!seen->insert(hash).second) return;
  CaptionExample ex;
  ex.image.width = frame.rgb.cols;
  ex.image.height = frame.rgb.rows;
  ex.image.rgb.assign(reinterpret_cast<const char*>(frame.rgb.data), bytes);
  ex.description = frame.description;
  for (const auto& e : frame.entities) {
    if (e.kind == env::EntityKind::kObject || e.kind == env::EntityKind::kHeldObject) ex.visible_objects.insert(e.type);
  }
  if (grid > 0 && !frame.labels.empty()) {
    // Pixel label -> region of its entity's type (instances of one type share a region).
    std::vector<int> region_of(256, -1);
    std::map<std::pair<std::string, bool>, int> by_type;
    for (const auto& e : frame.entities) {
      const bool rec = e.kind == env::EntityKind::kReceptacle;
      auto [it, added] = by_type.emplace(std::make_pair(e.type, rec), static_cast<int>(ex.regions.size()));
      if (added) ex.regions.push_back({e.type, rec, std::vector<int32_t>(grid * grid, 0)});
      region_of[e.label] = it->second;
    }
    const int rows = frame.labels.rows, cols = frame.labels.cols;
    for (int y = 0; y < rows; ++y) {
      const uint8_t* row = frame.labels.ptr<uint8_t>(y);
      const int gy = y * grid / rows;
      for (int x = 0; x < cols; ++x) {
        const int r = region_of[row[x]];
        if (row[x] != 0 && r >= 0) ex.regions[r].cell_pixels[gy * grid + x * grid / cols]++;
      }
    }
  }
  out->push_back(std::move(ex));
}

}  // namespace

absl::StatusOr<std::vector<CaptionExample>> CollectFrames(const FrameCollectionOptions& options) {
  auto set = env::GameSet::Create(options.split, options.seed);
  if (!set.ok()) return set.status();
  env::EnvOptions env_options;
  env_options.seed = options.seed;
  env_options.image_size = options.image_size;
  env::HouseholdEnv household(env_options);
  env::Renderer renderer(options.image_size);
  std::vector<CaptionExample> out;
  absl::flat_hash_set<std::string> seen;
  Rng rng(MixSeed(options.seed, 99));
  const int games = std::min(options.max_games, set->size());
  for (int g = 0; g < games && out.size() < options.max_frames; ++g) {
    auto game = set->Generate(g);
    if (!game.ok()) return game.status();
    auto summary = env::RunExpertEpisode(household, *game, &renderer, [&](const env::RolloutStep& s) {
      AddFrame(*s.frame, options.region_grid, &seen, &out);
    });
    if (!summary.ok()) return summary.status();
    household.Reset(*game);
    for (int k = 0; k < options.random_steps_per_game && !household.done(); ++k) {
      const auto& cmds = household.AdmissibleCommands();
      household.Step(cmds[rng.Uniform(cmds.size())]);
      AddFrame(renderer.Render(household), options.region_grid, &seen, &out);
    }
  }
  if (out.size() > options.max_frames) out.resize(options.max_frames);
  return out;
}

std::set<std::string> MentionedObjects(const std::string& text) {
  static const std::vector<std::pair<std::string, std::vector<std::string>>>* const kForms = [] {
    auto* forms = new std::vector<std::pair<std::string, std::vector<std::string>>>();
    const env::Catalog& cat = env::Catalog::Get();
    for (int o = 0; o < cat.num_object_types(); ++o) {
      const std::string& n = cat.object(o).natural;
      forms->push_back({n, {env::PluralNoun(n), n}});
    }
    std::sort(forms->begin(), forms->end(), [](const auto& a, const auto& b) { return a.first.size() > b.first.size(); });
    return forms;
  }();
  std::string work = " " + text + " ";
  for (char& c : work) {
    if (c == '.' || c == ',' || c == ';' || c == ':' || c == '!' || c == '?') c = ' ';
    c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  }
  std::set<std::string> found;
  for (const auto& [type, forms] : *kForms) {
    for (const std::string& f : forms) {
      const std::string needle = " " + f + " ";
      for (size_t pos = work.find(needle); pos != std::string::npos; pos = work.find(needle, pos)) {
        found.insert(type);
        // Blank the match so shorter names inside it ("knife" in "butter knife") don't count.
        std::fill(work.begin() + pos + 1, work.begin() + pos + needle.size() - 1, '#');
      }
    }
  }
  return found;
}

void MentionScore::Add(const std::set<std::string>& truth, const std::set<std::string>& mentioned) {
  for (const auto& m : mentioned) (truth.count(m) ? true_positives : false_positives)++;
  for (const auto& t : truth) false_negatives += mentioned.count(t) == 0;
}
double MentionScore::precision() const {
  const int64_t d = true_positives + false_positives;
  return d == 0 ? 1.0 : static_cast<double>(true_positives) / d;
}
double MentionScore::recall() const {
  const int64_t d = true_positives + false_negatives;
  return d == 0 ? 1.0 : static_cast<double>(true_positives) / d;
}

}  // namespace viper::captioner
