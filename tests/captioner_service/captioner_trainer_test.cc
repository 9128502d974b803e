// The household-frame dataset (mention parsing, dense region counts) and a few steps of the
// tiny-captioner trainer: its folder must stay a plain Florence-2 folder (the presence heads are
// training-only).
#include "captioner_service/captioner_trainer.h"

#include <algorithm>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>

#include "captioner_service/caption_dataset.h"
#include "captioner_service/florence_captioner.h"
#include "gtest/gtest.h"
#include "models/florence2.h"
#include "nlohmann/json.hpp"

namespace viper::captioner {
namespace {

TEST(CaptionDatasetTest, MentionedObjectsLongestNameWinsAndPluralsCount) {
  EXPECT_EQ(MentionedObjects("A counter top with a butter knife and two apples on it."),
            (std::set<std::string>{"apple", "butter knife"}));
  EXPECT_EQ(MentionedObjects("An empty shelf."), std::set<std::string>{});
}

TEST(CaptionDatasetTest, RegionsCountEveryLabelledPixelOnce) {
  FrameCollectionOptions fo;
  fo.split = env::Split::kTrain;
  fo.max_games = 2;
  fo.region_grid = 4;
  auto frames = CollectFrames(fo);
  ASSERT_TRUE(frames.ok()) << frames.status();
  ASSERT_FALSE(frames->empty());
  for (const auto& ex : *frames) {
    int64_t total = 0;
    std::set<std::string> drawn;
    for (const auto& r : ex.regions) {
      ASSERT_EQ(r.cell_pixels.size(), 16u);
      int64_t n = 0;
      for (int32_t c : r.cell_pixels) n += c;
      total += n;
      if (n > 0 && !r.receptacle) drawn.insert(r.type);
    }
    EXPECT_LE(total, static_cast<int64_t>(fo.image_size) * fo.image_size);
    // Every object type the description can name was drawn somewhere.
    for (const auto& t : ex.visible_objects)
      EXPECT_TRUE(drawn.count(t)) << t << " in \"" << ex.description << "\"";
  }
  fo.region_grid = 0;
  auto plain = CollectFrames(fo);
  ASSERT_TRUE(plain.ok());
  ASSERT_EQ(plain->size(), frames->size());
  EXPECT_TRUE(plain->front().regions.empty());
}

TEST(CaptionerTrainerTest, LengthBucketsPartitionTheFramesByTargetLength) {
  const std::vector<size_t> lengths = {40, 7, 12, 9, 33, 15, 8, 12, 11, 20};
  auto buckets = LengthBuckets(lengths, 3);
  ASSERT_EQ(buckets.size(), 3u);
  std::vector<int> seen(lengths.size(), 0);
  size_t previous_max = 0;
  for (const auto& b : buckets) {
    EXPECT_GE(b.size(), 3u);
    EXPECT_LE(b.size(), 4u);
    size_t lo = SIZE_MAX, hi = 0;
    for (int64_t i : b) {
      ++seen[i];
      lo = std::min(lo, lengths[i]);
      hi = std::max(hi, lengths[i]);
    }
    EXPECT_GE(lo, previous_max);  // groups do not overlap in length
    previous_max = hi;
  }
  for (int c : seen) EXPECT_EQ(c, 1);   // every frame in exactly one group
  EXPECT_EQ(buckets.back().back(), 0);  // the longest target ends the last group
  // One group is all the frames; more groups than frames leave one frame each.
  EXPECT_EQ(LengthBuckets(lengths, 1).front().size(), lengths.size());
  EXPECT_EQ(LengthBuckets(lengths, 50).size(), lengths.size());
}

TEST(CaptionerTrainerTest, FewStepsWriteALoadableFolderWithoutTheHeads) {
  const std::string dir = (std::filesystem::temp_directory_path() / "viper_trainer_test").string();
  std::filesystem::remove_all(dir);
  CaptionerTrainOptions o;
  o.out_dir = dir;
  o.max_games = 2;
  o.max_steps = 3;
  o.batch_size = 4;
  ASSERT_TRUE(TrainTinyCaptioner(o).ok());
  auto model = models::Florence2ModelImpl::FromFolder(dir);
  ASSERT_TRUE(model.ok()) << model.status();
  EXPECT_EQ((*model)->config().vision.embed_dim, o.vision_dims);
  EXPECT_EQ((*model)->config().vision.depths, o.vision_depths);
  std::ifstream info(dir + "/training_info.json");
  auto j = nlohmann::json::parse(info);
  EXPECT_EQ(j["steps"], 3);
  EXPECT_EQ(j["length_buckets"], o.length_buckets);
  auto cap = FlorenceCaptioner::Load(dir);
  ASSERT_TRUE(cap.ok()) << cap.status();
  EXPECT_EQ((*cap)->processor().size, o.image_size);
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace viper::captioner
