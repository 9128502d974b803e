#include "captioner_service/training/caption_dataset.h"

#include <algorithm>
#include <map>
#include <memory>
#include <thread>

#include "absl/container/flat_hash_set.h"
#include "common/hash.h"
#include "common/parallel_runner.h"
#include "captioner_service/florence/bicubic_resample.h"
#include "common/random.h"
#include "env/catalog.h"
#include "env/household_env.h"
#include "env/renderer.h"
#include "env/rollout.h"

namespace viper::captioner_service {

namespace {

// Appends the frame unless `known` (frames of earlier chunks, read-only here) or `game_seen` (this
// game's) has it; duplicates between the games of one chunk are dropped when they are merged.
// Most rendered frames are repeats, so they are skipped before the resize and the region counts.
void AddFrame(const env::Frame& frame, const FrameCollectionOptions& o, const absl::flat_hash_set<std::string>& known,
              absl::flat_hash_set<std::string>* game_seen, std::vector<CaptionExample>* out) {
  const size_t bytes = frame.rgb.total() * frame.rgb.elemSize();
  CaptionExample ex;
  ex.hash = Sha256Hex(frame.rgb.data, bytes);
  if (known.contains(ex.hash) || !game_seen->insert(ex.hash).second) return;
  const bool resize = o.stored_width > 0 && o.stored_height > 0 &&
                      (frame.rgb.cols != o.stored_width || frame.rgb.rows != o.stored_height);
  if (resize) {
    const std::vector<uint8_t> small =
        ResizeBicubicPil(frame.rgb.data, frame.rgb.cols, frame.rgb.rows, 3, o.stored_width, o.stored_height);
    ex.image.width = o.stored_width;
    ex.image.height = o.stored_height;
    ex.image.rgb.assign(small.begin(), small.end());
  } else {
    ex.image.width = frame.rgb.cols;
    ex.image.height = frame.rgb.rows;
    ex.image.rgb.assign(reinterpret_cast<const char*>(frame.rgb.data), bytes);
  }
  ex.description = frame.description;
  for (const auto& e : frame.entities) {
    if (e.kind == env::EntityKind::kObject || e.kind == env::EntityKind::kHeldObject) ex.visible_objects.insert(e.type);
  }
  const int grid_rows = o.region_rows, grid_cols = o.region_cols;
  if (grid_rows > 0 && grid_cols > 0 && !frame.labels.empty()) {
    // Pixel label -> region of its entity's type (instances of one type share a region).
    std::vector<int> region_of(256, -1);
    std::map<std::pair<std::string, bool>, int> by_type;
    for (const auto& e : frame.entities) {
      const bool rec = e.kind == env::EntityKind::kReceptacle;
      auto [it, added] = by_type.emplace(std::make_pair(e.type, rec), static_cast<int>(ex.regions.size()));
      if (added) ex.regions.push_back({e.type, rec, std::vector<int32_t>(grid_rows * grid_cols, 0)});
      region_of[e.label] = it->second;
    }
    const int rows = frame.labels.rows, cols = frame.labels.cols;
    std::vector<int> cell_x(cols);
    for (int x = 0; x < cols; ++x) cell_x[x] = x * grid_cols / cols;
    for (int y = 0; y < rows; ++y) {
      const uint8_t* row = frame.labels.ptr<uint8_t>(y);
      const int gy = y * grid_rows / rows;
      for (int x = 0; x < cols; ++x) {
        if (row[x] == 0) continue;
        const int r = region_of[row[x]];
        if (r >= 0) ex.regions[r].cell_pixels[gy * grid_cols + cell_x[x]]++;
      }
    }
  }
  out->push_back(std::move(ex));
}

}  // namespace

absl::StatusOr<std::vector<CaptionExample>> CollectFrames(const FrameCollectionOptions& options) {
  // Round r > 0 regenerates the split with a derived seed: new placements on its floor plans.
  const auto round_seed = [&](uint64_t r) { return r == 0 ? options.seed : MixSeed(options.seed, 0x5eed, r); };
  const int games = options.max_games;
  std::vector<env::GameSet> rounds;
  do {
    auto set = env::GameSet::Create(options.split, round_seed(rounds.size()));
    if (!set.ok()) return set.status();
    rounds.push_back(std::move(*set));
  } while (static_cast<int64_t>(rounds.size()) * rounds[0].size() < games);
  const int split_size = rounds[0].size();
  const int threads =
      options.threads > 0 ? options.threads : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  env::EnvOptions env_options;
  env_options.seed = options.seed;
  env_options.image_size = options.image_size;
  // One environment and renderer per thread; each game's frames depend only on the game (its
  // random steps draw from the game's own seed), so the result does not depend on `threads`.
  std::vector<std::unique_ptr<env::HouseholdEnv>> envs;
  std::vector<std::unique_ptr<env::Renderer>> renderers;
  for (int t = 0; t < threads; ++t) {
    envs.push_back(std::make_unique<env::HouseholdEnv>(env_options));
    renderers.push_back(std::make_unique<env::Renderer>(options.image_size));
  }
  ParallelRunner runner(threads);
  std::vector<CaptionExample> out;
  absl::flat_hash_set<std::string> seen;
  // A few games per thread at a time, merged in game order, until enough frames.
  const int chunk = 8 * threads;
  for (int first = 0; first < games && out.size() < options.max_frames; first += chunk) {
    const int count = std::min(chunk, games - first);
    std::vector<std::vector<CaptionExample>> per_game(count);
    std::vector<absl::Status> status(count);
    const absl::Status ran = runner.Run([&](int t) {
      for (int k = t; k < count; k += threads) {
        const int g = first + k;
        auto game = rounds[g / split_size].Generate(g % split_size);
        if (!game.ok()) {
          status[k] = game.status();
          continue;
        }
        env::HouseholdEnv& household = *envs[t];
        const env::Renderer& renderer = *renderers[t];
        std::vector<CaptionExample>& frames = per_game[k];
        absl::flat_hash_set<std::string> game_seen;
        auto summary = env::RunExpertEpisode(household, *game, &renderer, [&](const env::RolloutStep& s) {
          AddFrame(*s.frame, options, seen, &game_seen, &frames);
        });
        if (!summary.ok()) {
          status[k] = summary.status();
          continue;
        }
        household.Reset(*game);
        Rng rng(MixSeed(round_seed(g / split_size), 99, static_cast<uint64_t>(g % split_size)));
        for (int r = 0; r < options.random_steps_per_game && !household.done(); ++r) {
          const auto& cmds = household.AdmissibleCommands();
          household.Step(cmds[rng.Uniform(cmds.size())]);
          AddFrame(renderer.Render(household), options, seen, &game_seen,
                   &frames);
        }
      }
    });
    if (!ran.ok()) return ran;
    for (int k = 0; k < count; ++k) {
      if (!status[k].ok()) return status[k];
      for (CaptionExample& ex : per_game[k]) {
        if (seen.insert(ex.hash).second) out.push_back(std::move(ex));
      }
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

}  // namespace viper::captioner_service
