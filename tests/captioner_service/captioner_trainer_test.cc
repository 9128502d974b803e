// The household-frame dataset (mention parsing, dense region counts) and a few steps of the
// tiny-captioner trainer: its folder must stay a plain Florence-2 folder (the presence heads are
// training-only).
#include <filesystem>
#include <fstream>
#include <string>

#include "captioner_service/training/caption_dataset.h"
#include "captioner_service/training/captioner_trainer.h"
#include "captioner_service/florence/florence_captioner.h"
#include "gtest/gtest.h"
#include "models/florence2/florence2.h"
#include "nlohmann/json.hpp"

namespace viper::captioner_service {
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
  fo.region_rows = 4;
  fo.region_cols = 6;  // not square, as for a wide model input
  auto frames = CollectFrames(fo);
  ASSERT_TRUE(frames.ok()) << frames.status();
  ASSERT_FALSE(frames->empty());
  for (const auto& ex : *frames) {
    int64_t total = 0;
    std::set<std::string> drawn;
    for (const auto& r : ex.regions) {
      ASSERT_EQ(r.cell_pixels.size(), 24u);
      int64_t n = 0;
      for (int32_t c : r.cell_pixels) n += c;
      total += n;
      if (n > 0 && !r.receptacle) drawn.insert(r.type);
    }
    EXPECT_LE(total, static_cast<int64_t>(fo.image_size) * fo.image_size);
    // Every object type the description can name was drawn somewhere.
    for (const auto& t : ex.visible_objects) EXPECT_TRUE(drawn.count(t)) << t << " in \"" << ex.description << "\"";
  }
  fo.region_rows = fo.region_cols = 0;
  auto plain = CollectFrames(fo);
  ASSERT_TRUE(plain.ok());
  ASSERT_EQ(plain->size(), frames->size());
  EXPECT_TRUE(plain->front().regions.empty());
}

TEST(CaptionDatasetTest, FramesDoNotDependOnTheThreadCount) {
  FrameCollectionOptions fo;
  fo.split = env::Split::kValidUnseen;
  fo.max_games = 11;  // not a multiple of a round of games
  fo.image_size = 64;
  auto one = CollectFrames(fo);
  ASSERT_TRUE(one.ok()) << one.status();
  fo.threads = 3;
  auto three = CollectFrames(fo);
  ASSERT_TRUE(three.ok()) << three.status();
  ASSERT_EQ(one->size(), three->size());
  std::set<std::string> distinct;
  for (size_t i = 0; i < one->size(); ++i) {
    EXPECT_EQ((*one)[i].hash, (*three)[i].hash) << i;
    EXPECT_EQ((*one)[i].description, (*three)[i].description) << i;
    distinct.insert((*one)[i].hash);
  }
  EXPECT_EQ(distinct.size(), one->size());  // duplicates across games were dropped
  fo.max_frames = 5;
  auto capped = CollectFrames(fo);
  ASSERT_TRUE(capped.ok());
  ASSERT_EQ(capped->size(), 5u);
  EXPECT_EQ(capped->back().hash, (*one)[4].hash);
}

// Options for a few steps on 2 games into a fresh temporary folder named `name`.
CaptionerTrainOptions FewStepOptions(const std::string& name, int steps, int batch_size) {
  CaptionerTrainOptions o;
  o.out_dir = (std::filesystem::temp_directory_path() / name).string();
  std::filesystem::remove_all(o.out_dir);
  o.max_games = 2;
  o.max_steps = steps;
  o.batch_size = batch_size;
  return o;
}

TEST(CaptionerTrainerTest, FewStepsWriteALoadableFolderWithoutTheHeads) {
  CaptionerTrainOptions o = FewStepOptions("viper_trainer_test", 3, 4);
  const std::string dir = o.out_dir;
  o.text_encoder_layers = 2;  // unlike the decoder's 1: the folder must say which is which
  o.text_decoder_layers = 1;
  ASSERT_TRUE(TrainTinyCaptioner(o).ok());
  auto model = models::Florence2ModelImpl::FromFolder(dir);
  ASSERT_TRUE(model.ok()) << model.status();
  EXPECT_EQ((*model)->config().vision.embed_dim, o.vision_dims);
  EXPECT_EQ((*model)->config().vision.depths, o.vision_depths);
  EXPECT_EQ((*model)->config().text.encoder_layers, 2);
  EXPECT_EQ((*model)->config().text.decoder_layers, 1);
  std::ifstream info(dir + "/training_info.json");
  auto j = nlohmann::json::parse(info);
  EXPECT_EQ(j["steps"], 3);
  auto cap = FlorenceCaptioner::Load(dir);
  ASSERT_TRUE(cap.ok()) << cap.status();
  EXPECT_EQ((*cap)->processor().width, o.image_width);
  EXPECT_EQ((*cap)->processor().height, o.image_height);

  // The service resizes on the request's thread (PrepareForBatch); the caption must not change.
  Image frame;
  frame.width = 300;
  frame.height = 200;
  for (int i = 0; i < frame.width * frame.height * 3; ++i) frame.rgb.push_back(static_cast<char>((i * 37) % 251));
  const Image prepared = (*cap)->PrepareForBatch(frame);
  EXPECT_EQ(prepared.width, o.image_width);
  EXPECT_EQ(prepared.height, o.image_height);
  EXPECT_EQ(prepared.rgb.size(), static_cast<size_t>(o.image_width * o.image_height * 3));
  auto raw_pixels = PreprocessImages({&frame}, (*cap)->processor());
  auto prepared_pixels = PreprocessImages({&prepared}, (*cap)->processor());
  ASSERT_TRUE(raw_pixels.ok() && prepared_pixels.ok());
  EXPECT_TRUE(torch::equal(*raw_pixels, *prepared_pixels));
  CaptionSettings settings;
  settings.max_new_tokens = 8;
  auto from_raw = (*cap)->Caption({&frame}, settings);
  auto from_prepared = (*cap)->Caption({&prepared}, settings);
  ASSERT_TRUE(from_raw.ok() && from_prepared.ok());
  EXPECT_EQ(*from_raw, *from_prepared);
  std::filesystem::remove_all(dir);
}

// A wide input (more columns of image tokens than rows, for rows of objects): the frames, the
// presence grids, the saved config and the processor all follow width x height.
TEST(CaptionerTrainerTest, WideInputTrainsAndCaptionsAtItsOwnSize) {
  CaptionerTrainOptions o = FewStepOptions("viper_trainer_wide_test", 2, 4);
  const std::string dir = o.out_dir;
  o.image_width = 64;   // DaViT grids 16, 8, 4, 4 across
  o.image_height = 48;  // and 12, 6, 3, 3 down
  std::vector<std::string> lines;
  o.progress = [&](const std::string& line) { lines.push_back(line); };
  ASSERT_TRUE(TrainTinyCaptioner(o).ok());
  bool grid_line = false;
  for (const auto& line : lines) grid_line = grid_line || line.find("on a 4x3 grid") != std::string::npos;
  EXPECT_TRUE(grid_line) << "no progress line names the 4x3 presence grid";
  auto model = models::Florence2ModelImpl::FromFolder(dir);
  ASSERT_TRUE(model.ok()) << model.status();
  EXPECT_EQ((*model)->config().image_width, 64);
  EXPECT_EQ((*model)->config().image_height, 48);
  auto cap = FlorenceCaptioner::Load(dir);
  ASSERT_TRUE(cap.ok()) << cap.status();
  EXPECT_EQ((*cap)->processor().width, 64);
  EXPECT_EQ((*cap)->processor().height, 48);
  Image frame;
  frame.width = frame.height = 100;
  frame.rgb.assign(100 * 100 * 3, static_cast<char>(120));
  const Image prepared = (*cap)->PrepareForBatch(frame);
  EXPECT_EQ(prepared.width, 64);
  EXPECT_EQ(prepared.height, 48);
  auto pixels = PreprocessImages({&frame}, (*cap)->processor());
  ASSERT_TRUE(pixels.ok()) << pixels.status();
  EXPECT_EQ(pixels->sizes(), (c10::IntArrayRef{1, 3, 48, 64}));
  torch::NoGradGuard no_grad;
  EXPECT_EQ((*model)->EncodeImage(*pixels).size(1), 1 + 4 * 3);
  CaptionSettings settings;
  settings.max_new_tokens = 6;
  auto captions = (*cap)->Caption({&frame}, settings);
  ASSERT_TRUE(captions.ok()) << captions.status();
  std::filesystem::remove_all(dir);
}

// Presence targets are pooled from the finest supervised grid, so each later stage's grid must
// divide it: 72 px gives 18, 9, 5, 5, and 5 does not divide 9.
TEST(CaptionerTrainerTest, GridsThatCannotBePooledAreRefusedUpFront) {
  CaptionerTrainOptions o = FewStepOptions("viper_trainer_bad_grid_test", 1, 4);
  o.image_width = o.image_height = 72;
  o.aux_first_stage = 1;
  const absl::Status s = TrainTinyCaptioner(o);
  ASSERT_FALSE(s.ok());
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("does not divide"), std::string::npos) << s;
  EXPECT_NE(s.message().find("72x72"), std::string::npos) << s;
  o.image_width = o.image_height = 16;
  const absl::Status small = TrainTinyCaptioner(o);
  ASSERT_FALSE(small.ok());
  EXPECT_NE(small.message().find("32 to 4096"), std::string::npos) << small;
  std::filesystem::remove_all(o.out_dir);
}

// The default has no text-encoder layers: the folder must load and caption with the encoder's
// embeddings and final norm alone (and its weights must hold no encoder layer).
TEST(CaptionerTrainerTest, NoEncoderLayersTrainsLoadsAndCaptions) {
  CaptionerTrainOptions o = FewStepOptions("viper_trainer_no_encoder_test", 2, 4);
  const std::string dir = o.out_dir;
  o.text_encoder_layers = 0;
  ASSERT_TRUE(TrainTinyCaptioner(o).ok());
  auto model = models::Florence2ModelImpl::FromFolder(dir);
  ASSERT_TRUE(model.ok()) << model.status();
  EXPECT_EQ((*model)->config().text.encoder_layers, 0);
  int encoder_tensors = 0;
  for (const auto& [name, tensor] : (*model)->NamedTensors()) {
    EXPECT_EQ(name.find("encoder.layers."), std::string::npos) << name;
    encoder_tensors += name.find("encoder.layernorm_embedding.") != std::string::npos;
  }
  EXPECT_EQ(encoder_tensors, 2);  // its final norm's weight and bias are still there
  auto cap = FlorenceCaptioner::Load(dir);
  ASSERT_TRUE(cap.ok()) << cap.status();
  Image frame;
  frame.width = frame.height = 64;
  frame.rgb.assign(64 * 64 * 3, static_cast<char>(90));
  CaptionSettings settings;
  settings.max_new_tokens = 6;
  auto captions = (*cap)->Caption({&frame, &frame}, settings);
  ASSERT_TRUE(captions.ok()) << captions.status();
  ASSERT_EQ(captions->size(), 2u);
  EXPECT_EQ((*captions)[0], (*captions)[1]);
  std::filesystem::remove_all(dir);
}

// The shards' losses are normalised by the whole batch and their gradients summed, so two or
// three worker threads take the same steps as one (up to float summation order), and a run with
// the same seed repeats exactly (the presence heads are seeded too).
TEST(CaptionerTrainerTest, DataParallelThreadsTakeTheSameStepsAsOne) {
  auto train = [](int threads, const std::string& name) {
    CaptionerTrainOptions o = FewStepOptions(name, 3, /*batch_size=*/5);  // shards of 3 + 2 and 2 + 2 + 1
    const std::string dir = o.out_dir;
    o.learning_rate = 0.02;  // large, so that a wrong gradient shows in the later steps' losses
    o.threads = threads;
    EXPECT_TRUE(TrainTinyCaptioner(o).ok());
    std::ifstream info(dir + "/training_info.json");
    auto j = nlohmann::json::parse(info);
    std::filesystem::remove_all(dir);
    EXPECT_EQ(j["threads"], threads);
    return std::make_pair(j["final_loss_ema"].get<double>(), j["final_aux_loss_ema"].get<double>());
  };
  const auto one = train(1, "viper_trainer_t1");
  EXPECT_EQ(train(1, "viper_trainer_t1b"), one);
  for (int threads : {2, 3}) {
    const auto sharded = train(threads, "viper_trainer_t" + std::to_string(threads));
    EXPECT_NEAR(sharded.first, one.first, 1e-6 * one.first) << threads << " threads";
    EXPECT_NEAR(sharded.second, one.second, 1e-6 * one.second) << threads << " threads";
  }
}

// With ema_decay the folder holds the average, not the last step's weights: the same seed without
// it saves different weights; a decay of 1 (never moving) is refused.
TEST(CaptionerTrainerTest, EmaDecaySavesTheAverageOfTheWeights) {
  auto train = [](double ema_decay, const std::string& name) -> std::vector<torch::Tensor> {
    CaptionerTrainOptions o = FewStepOptions(name, 4, 4);
    const std::string dir = o.out_dir;
    o.learning_rate = 0.02;
    o.ema_decay = ema_decay;
    const absl::Status trained = TrainTinyCaptioner(o);
    if (ema_decay >= 1) {
      EXPECT_EQ(trained.code(), absl::StatusCode::kInvalidArgument);
      EXPECT_NE(trained.message().find("ema_decay"), std::string::npos) << trained;
      return {};
    }
    EXPECT_TRUE(trained.ok()) << trained;
    auto model = models::Florence2ModelImpl::FromFolder(dir);
    EXPECT_TRUE(model.ok()) << model.status();
    std::ifstream info(dir + "/training_info.json");
    EXPECT_EQ(nlohmann::json::parse(info)["ema_decay"], ema_decay);
    std::vector<torch::Tensor> weights;
    for (const auto& p : (*model)->parameters()) weights.push_back(p.detach().clone());
    std::filesystem::remove_all(dir);
    return weights;
  };
  const auto last = train(0, "viper_trainer_ema0");
  const auto again = train(0, "viper_trainer_ema0b");
  const auto averaged = train(0.5, "viper_trainer_ema05");
  ASSERT_EQ(last.size(), averaged.size());
  ASSERT_EQ(last.size(), again.size());
  int differing = 0;
  for (size_t i = 0; i < last.size(); ++i) {
    EXPECT_TRUE(torch::equal(last[i], again[i])) << i;  // a run repeats, so the difference is the average's
    differing += !torch::allclose(last[i], averaged[i]);
  }
  EXPECT_GT(differing, static_cast<int>(last.size()) / 2);
  EXPECT_TRUE(train(1.0, "viper_trainer_ema1").empty());
}

TEST(CaptionerTrainerTest, DecoderRunsSplitOffLongTargetsWhenPaddingCostsMoreThanAPass) {
  EXPECT_TRUE(DecoderLengthRuns({}, 48).empty());
  EXPECT_EQ(DecoderLengthRuns({20, 20, 19, 19}, 48), (std::vector<size_t>{0}));  // little padding
  // One 60-token room overview among short captions: 16 x 60 = 960 padded against 60 + 15 x 14 +
  // one more pass.
  std::vector<size_t> lengths = {60};
  for (int i = 0; i < 15; ++i) lengths.push_back(14);
  EXPECT_EQ(DecoderLengthRuns(lengths, 48), (std::vector<size_t>{0, 1}));
  EXPECT_EQ(DecoderLengthRuns(lengths, 5000), (std::vector<size_t>{0}));  // a pass dearer than padding
  EXPECT_EQ(DecoderLengthRuns({60, 60, 30, 30, 30, 30, 10, 10, 10, 10, 10, 10}, 10), (std::vector<size_t>{0, 2, 6}));
  EXPECT_THROW(DecoderLengthRuns({10, 20}, 48), c10::Error);
}

}  // namespace
}  // namespace viper::captioner_service
