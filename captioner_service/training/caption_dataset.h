// Frames of the household environment with their ground-truth descriptions, for training and
// scoring captioners, and the object-mention metric that scores a caption against the frame.
#pragma once

#include <set>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "captioner_service/captioner.h"
#include "env/game.h"

namespace viper::captioner_service {

// Where one entity type is visible: its visible pixels in each cell of a rows × cols split of
// the frame (row-major). For dense training targets.
struct TypeRegion {
  std::string type;       // natural type ("apple", "counter top")
  bool receptacle = false;
  std::vector<int32_t> cell_pixels;
};

struct CaptionExample {
  Image image;
  std::string hash;                       // SHA-256 of the RGB bytes (frames are distinct by it)
  std::string description;                // the renderer's ground truth
  std::set<std::string> visible_objects;  // natural object types visible in the frame
  std::vector<TypeRegion> regions;        // only when FrameCollectionOptions::region_rows/cols > 0
};

struct FrameCollectionOptions {
  env::Split split = env::Split::kTrain;
  uint64_t seed = env::kDefaultGenerationSeed;
  // Games beyond the split's size come from the split generated again with derived seeds: new
  // object placements on the same floor plans (more training data than the split has).
  int max_games = 400;
  int image_size = 300;  // render size
  // > 0 (both): images are kept resized to stored_width x stored_height (Pillow bicubic, as the
  // image processor resizes), to hold many frames in little memory; regions are still counted at
  // the render size.
  int stored_width = 0;
  int stored_height = 0;
  // Besides the expert's frames, this many random-agent steps per game (views the expert
  // never shows: open drawers, far receptacles).
  int random_steps_per_game = 6;
  size_t max_frames = 20000;
  // Games rendered in parallel (0: one thread per core); the frames do not depend on it.
  int threads = 0;
  // > 0 (both): fill CaptionExample::regions on a region_rows × region_cols split of each frame.
  int region_rows = 0;
  int region_cols = 0;
};

// Distinct frames (by image bytes) from expert (and random) episodes, in game order.
absl::StatusOr<std::vector<CaptionExample>> CollectFrames(const FrameCollectionOptions& options);

// Object types a caption mentions (singular or plural, whole words, longest names first so
// "butter knife" is not also a "knife").
std::set<std::string> MentionedObjects(const std::string& text);

struct MentionScore {
  int64_t true_positives = 0, false_positives = 0, false_negatives = 0;
  void Add(const std::set<std::string>& truth, const std::set<std::string>& mentioned);
  double precision() const;
  double recall() const;
};

}  // namespace viper::captioner_service
