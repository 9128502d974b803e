#include "env/renderer.h"

#include "absl/strings/match.h"
#include "common/hash.h"
#include "env/catalog.h"
#include "env/rollout.h"
#include "gtest/gtest.h"

namespace viper::env {
namespace {

// SHA-256 over every text, admissible list and frame of the expert's episodes on some games.
std::string EpisodeHash(uint64_t seed, Split split, int games, int image_size) {
  EnvOptions options;
  options.seed = seed;
  options.image_size = image_size;
  HouseholdEnv env(options);
  Renderer renderer(image_size);
  auto set = GameSet::Create(split, seed);
  Sha256 hash;
  for (int g = 0; g < games; ++g) {
    auto s = RunExpertEpisode(env, *set->Generate(g), &renderer, [&](const RolloutStep& step) {
      hash.Update(step.observation);
      for (const auto& c : step.admissible) hash.Update(c);
      hash.Update(step.action);
      hash.Update(step.frame->rgb.data, step.frame->rgb.total() * step.frame->rgb.elemSize());
      hash.Update(step.frame->description);
    });
    EXPECT_TRUE(s.ok());
  }
  return hash.HexDigest();
}

TEST(RendererTest, SameSeedSameBytes) {
  const std::string a = EpisodeHash(11, Split::kValidUnseen, 8, 300);
  const std::string b = EpisodeHash(11, Split::kValidUnseen, 8, 300);
  EXPECT_EQ(a, b);
  EXPECT_EQ(a.size(), 64u);
  EXPECT_NE(a, EpisodeHash(12, Split::kValidUnseen, 8, 300));
  EXPECT_EQ(EpisodeHash(11, Split::kTrain, 4, 96), EpisodeHash(11, Split::kTrain, 4, 96));
}

class RendererFrameTest : public ::testing::Test {
 protected:
  void SetUp() override {
    set_ = *GameSet::Create(Split::kTrain, kDefaultGenerationSeed);
  }
  GameSet set_ = *GameSet::Create(Split::kTrain, 1);
};

TEST_F(RendererFrameTest, FrameShapesBoxesMasksAndDescriptions) {
  HouseholdEnv env;
  Renderer renderer;
  int object_frames = 0;
  for (int g = 0; g < 30; ++g) {
    auto s = RunExpertEpisode(env, *set_.Generate(g), &renderer, [&](const RolloutStep& step) {
      const Frame& f = *step.frame;
      ASSERT_EQ(f.rgb.rows, 300);
      ASSERT_EQ(f.rgb.cols, 300);
      ASSERT_EQ(f.rgb.type(), CV_8UC3);
      ASSERT_EQ(f.labels.type(), CV_8UC1);
      EXPECT_FALSE(f.description.empty());
      for (size_t i = 0; i < f.entities.size(); ++i) {
        const RenderedEntity& e = f.entities[i];
        EXPECT_GT(e.box.area(), 0) << e.name;
        // No instance numbers in what a picture can say.
        EXPECT_EQ(e.type.find_first_of("0123456789"), std::string::npos);
        const cv::Mat mask = f.Mask(i);
        const int visible = cv::countNonZero(mask);
        if (e.kind != EntityKind::kReceptacle) {
          // Objects may be partly hidden but every visible pixel lies inside the true box.
          cv::Mat outside = mask.clone();
          outside(e.box).setTo(0);
          EXPECT_EQ(cv::countNonZero(outside), 0) << e.name;
          if (e.kind == EntityKind::kObject) {
            EXPECT_GT(visible, 20) << e.name;
            // "a butter knife", or "two butter knives" when there are several.
            EXPECT_TRUE(f.description.find(e.type) != std::string::npos ||
                        f.description.find(PluralNoun(e.type)) != std::string::npos)
                << e.type << " | " << f.description;
            ++object_frames;
          }
        }
      }
      EXPECT_EQ(f.description.find_first_of("0123456789"), std::string::npos) << f.description;
    });
    ASSERT_TRUE(s.ok());
  }
  EXPECT_GT(object_frames, 100);
}

TEST_F(RendererFrameTest, ClosedReceptacleHidesItsObjects) {
  HouseholdEnv env;
  Renderer renderer;
  // Find a game with an object inside an openable receptacle.
  for (int g = 0; g < 200; ++g) {
    Game game = *set_.Generate(g);
    for (const auto& o : game.objects) {
      const auto& rec = game.plan->receptacles[o.receptacle];
      if (!Catalog::Get().receptacle(rec.type).openable) continue;
      env.Reset(game);
      env.Step("go to " + rec.name);
      Frame closed = renderer.Render(env);
      EXPECT_TRUE(absl::StartsWith(closed.description, "A closed ")) << closed.description;
      for (const auto& e : closed.entities) EXPECT_NE(e.kind, EntityKind::kObject);
      env.Step("open " + rec.name);
      Frame open = renderer.Render(env);
      bool found = false;
      for (const auto& e : open.entities) found |= e.name == o.name;
      EXPECT_TRUE(found) << o.name;
      EXPECT_TRUE(absl::StartsWith(open.description, "An open ")) << open.description;
      return;
    }
  }
  FAIL() << "no object in an openable receptacle";
}

TEST_F(RendererFrameTest, HeldObjectAndSmallFrames) {
  HouseholdEnv env;
  Renderer small(96);
  bool saw_held = false;
  auto s = RunExpertEpisode(env, *set_.Generate(0), &small, [&](const RolloutStep& step) {
    EXPECT_EQ(step.frame->rgb.rows, 96);
    for (const auto& e : step.frame->entities) {
      EXPECT_LE(e.box.x + e.box.width, 96);
      if (e.kind == EntityKind::kHeldObject) {
        saw_held = true;
        EXPECT_NE(step.frame->description.find("held in the foreground"), std::string::npos);
      }
    }
  });
  ASSERT_TRUE(s.ok());
  EXPECT_TRUE(saw_held);
}

TEST(RendererPngTest, EncodesPng) {
  cv::Mat img(10, 12, CV_8UC3, cv::Scalar(255, 0, 0));
  auto png = EncodePng(img);
  ASSERT_TRUE(png.ok());
  EXPECT_EQ(png->substr(1, 3), "PNG");
  EXPECT_FALSE(WritePng(img, "/nonexistent-dir/x.png").ok());
}

}  // namespace
}  // namespace viper::env
