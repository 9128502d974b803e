// The household-frame dataset (mention parsing, dense region counts) and a few steps of the
// tiny-captioner trainer: its folder must stay a plain Florence-2 folder (the presence heads are
// training-only).
#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>

#include "captioner_service/caption_dataset.h"
#include "captioner_service/captioner_trainer.h"
#include "captioner_service/florence_captioner.h"
#include "env/catalog.h"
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
    for (const auto& t : ex.visible_objects) EXPECT_TRUE(drawn.count(t)) << t << " in \"" << ex.description << "\"";
  }
  fo.region_grid = 0;
  auto plain = CollectFrames(fo);
  ASSERT_TRUE(plain.ok());
  ASSERT_EQ(plain->size(), frames->size());
  EXPECT_TRUE(plain->front().regions.empty());
}

// The count targets say what the description says: "two baseball bats" is a count of 2.
TEST(CaptionDatasetTest, ObjectCountsMatchTheDescription) {
  FrameCollectionOptions fo;
  fo.split = env::Split::kTrain;
  fo.max_games = 20;
  auto frames = CollectFrames(fo);
  ASSERT_TRUE(frames.ok()) << frames.status();
  int duplicates = 0;
  for (const auto& ex : *frames) {
    for (const auto& [type, n] : ex.object_counts) {
      ASSERT_GE(n, 1);
      EXPECT_TRUE(ex.visible_objects.count(type)) << type;
      if (n == 2) {
        ++duplicates;
        EXPECT_NE(ex.description.find("two " + env::PluralNoun(type)), std::string::npos)
            << type << " in \"" << ex.description << "\"";
      }
    }
  }
  EXPECT_GT(duplicates, 0) << "no frame of 20 games shows two objects of one type";
}

TEST(CaptionerTrainerTest, CountLossTrainsAndStaysOutOfTheFolder) {
  const std::string dir = (std::filesystem::temp_directory_path() / "viper_trainer_count_test").string();
  std::filesystem::remove_all(dir);
  CaptionerTrainOptions o;
  o.out_dir = dir;
  o.max_games = 2;
  o.max_steps = 3;
  o.batch_size = 4;
  o.count_weight = 1.0;
  ASSERT_TRUE(TrainTinyCaptioner(o).ok());
  auto j = nlohmann::json::parse(std::ifstream(dir + "/training_info.json"));
  const double count_loss = j["final_count_loss_ema"];
  // 84-odd types x ln 4 at the start: far from zero, and finite.
  EXPECT_GT(count_loss, 1.0);
  EXPECT_TRUE(std::isfinite(count_loss));
  EXPECT_TRUE(FlorenceCaptioner::Load(dir).ok());
  std::filesystem::remove_all(dir);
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
  auto cap = FlorenceCaptioner::Load(dir);
  ASSERT_TRUE(cap.ok()) << cap.status();
  EXPECT_EQ((*cap)->processor().size, o.image_size);
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace viper::captioner
