// Florence-2 against transformers' native Florence2ForConditionalGeneration: a tiny random model
// written by tools/hf-reference/florence2_reference.py (transformers, CPU, float32, eager
// attention; a non-square image, windows that pad, right-padded prompts of two lengths), loaded
// through Florence2ModelImpl::FromFolder and compared with what transformers computed on it.
// Bars: image tokens, encoder states and teacher-forced logits |Δ| <= 1e-4; generate() ids
// identical (greedy, and beam search 3 with repetition penalty 1.08 and no-repeat 3-grams).
#include <torch/torch.h>

#include <cstdlib>
#include <fstream>
#include <functional>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "gtest/gtest.h"
#include "models/florence2/florence2.h"
#include "models/generation/generation.h"
#include "nlohmann/json.hpp"
#include "tests/models/hf_reference_io.h"

namespace viper::models {
namespace {

using json = nlohmann::json;
using hf_reference::MaxAbsDiff;
using hf_reference::SourceDir;
using hf_reference::ToTensor;

constexpr double kBar = 1e-4;
constexpr char kCommand[] =
    ".venv/bin/python tools/hf-reference/florence2_reference.py build/hf_reference";

std::string CaseDir() { return hf_reference::ReferenceDir() + "/florence2_native"; }

torch::Tensor IdTensor(const json& nested) { return ToTensor(nested).to(torch::kInt64); }

struct Case {
  std::shared_ptr<Florence2ModelImpl> model;
  json ref;
  torch::Tensor pixels, text_ids, text_mask;
};

// Fails (never skips) when the reference has not been generated.
Case LoadCase() {
  Case c;
  const std::string dir = CaseDir();
  std::ifstream in(dir + "/reference.json");
  if (!in) {
    ADD_FAILURE() << "missing " << dir << "/reference.json; generate it with: " << kCommand;
    return c;
  }
  std::stringstream s;
  s << in.rdbuf();
  c.ref = json::parse(s.str());
  auto model = Florence2ModelImpl::FromFolder(dir);
  EXPECT_TRUE(model.ok()) << model.status();
  if (!model.ok()) return c;
  c.model = *model;
  c.model->eval();
  c.pixels = ToTensor(c.ref["pixel_values"]).to(torch::kFloat32);
  c.text_ids = IdTensor(c.ref["text_ids"]);
  c.text_mask = IdTensor(c.ref["text_mask"]).to(torch::kBool);
  return c;
}

// The folder is what it claims: the features the comparisons rely on are present.
TEST(Florence2HfReference, FolderLoadsWithTheReferenceShapes) {
  Case c = LoadCase();
  ASSERT_NE(c.model, nullptr);
  const Florence2Config& config = c.model->config();
  const int64_t H = c.pixels.size(2), W = c.pixels.size(3);
  EXPECT_NE(H, W);
  // preprocessor_config.json supplies the image size.
  EXPECT_EQ(config.image_height, H);
  EXPECT_EQ(config.image_width, W);
  EXPECT_EQ(config.NumImageTokens(H, W), c.ref["num_image_tokens"].get<int64_t>());
  EXPECT_EQ(config.image_token_id, c.ref["image_token_id"].get<int64_t>());
  EXPECT_LT(config.image_token_id, config.text.vocab_size);
  EXPECT_TRUE(config.tie_word_embeddings);
  // Right padding: the prompts differ in length.
  EXPECT_FALSE(c.text_mask.all().item<bool>());
}

TEST(Florence2HfReference, ImageTokensMatchTransformers) {
  Case c = LoadCase();
  ASSERT_NE(c.model, nullptr);
  torch::NoGradGuard no_grad;
  std::vector<DaViTFeatures> stages;
  const torch::Tensor tokens = c.model->EncodeImage(c.pixels, &stages);
  ASSERT_FALSE(stages.empty());
  EXPECT_EQ(stages.back().height, c.ref["feature_height"].get<int64_t>());
  EXPECT_EQ(stages.back().width, c.ref["feature_width"].get<int64_t>());
  const torch::Tensor want_features = ToTensor(c.ref["vision_features"]);
  ASSERT_EQ(stages.back().tokens.sizes(), want_features.sizes());
  const double features = MaxAbsDiff(stages.back().tokens, want_features);
  const torch::Tensor want = ToTensor(c.ref["image_tokens"]);
  ASSERT_EQ(tokens.sizes(), want.sizes());
  const double d = MaxAbsDiff(tokens, want);
  RecordProperty("max_vision_feature_diff", absl::StrCat(features));
  RecordProperty("max_image_token_diff", absl::StrCat(d));
  EXPECT_LE(features, kBar) << "DaViT last stage";
  EXPECT_LE(d, kBar) << "projected image tokens";
}

TEST(Florence2HfReference, EncoderAndTeacherForcedLogitsMatchTransformers) {
  Case c = LoadCase();
  ASSERT_NE(c.model, nullptr);
  torch::NoGradGuard no_grad;
  const auto enc = c.model->Encode(c.pixels, c.text_ids, c.text_mask);
  const torch::Tensor want_hidden = ToTensor(c.ref["encoder_hidden"]);
  ASSERT_EQ(enc.hidden.sizes(), want_hidden.sizes());
  // Every position, padded ones included: both sides mask keys only.
  const double hidden = MaxAbsDiff(enc.hidden, want_hidden);
  const torch::Tensor logits = c.model->DecodeLogits(IdTensor(c.ref["decoder_ids"]), {}, enc);
  const torch::Tensor want = ToTensor(c.ref["logits"]);
  ASSERT_EQ(logits.sizes(), want.sizes());
  const double d = MaxAbsDiff(logits, want);
  RecordProperty("max_encoder_hidden_diff", absl::StrCat(hidden));
  RecordProperty("max_logit_diff", absl::StrCat(d));
  EXPECT_LE(hidden, kBar) << "encoder last hidden state";
  EXPECT_LE(d, kBar) << "teacher-forced decoder logits";
}

GenerationOptions OptionsFrom(const json& s) {
  GenerationOptions o;
  o.max_new_tokens = s["max_new_tokens"].get<int>();
  o.num_beams = s["num_beams"].get<int>();
  o.repetition_penalty = s["repetition_penalty"].get<double>();
  o.no_repeat_ngram_size = s["no_repeat_ngram_size"].get<int>();
  o.length_penalty = s["length_penalty"].get<double>();
  o.early_stopping = s.value("early_stopping", false);
  o.decoder_start_token_id = s["decoder_start_token_id"].get<int64_t>();
  o.forced_bos_token_id =
      s["forced_bos_token_id"].is_null() ? -1 : s["forced_bos_token_id"].get<int64_t>();
  o.forced_eos_token_id =
      s["forced_eos_token_id"].is_null() ? -1 : s["forced_eos_token_id"].get<int64_t>();
  o.eos_token_id = s["eos_token_id"].get<int64_t>();
  o.pad_token_id = s["pad_token_id"].get<int64_t>();
  return o;
}

class Florence2HfGeneration : public ::testing::TestWithParam<const char*> {};

TEST_P(Florence2HfGeneration, IdsMatchTransformersGenerate) {
  Case c = LoadCase();
  ASSERT_NE(c.model, nullptr);
  const json& gen = c.ref["generation"][GetParam()];
  ASSERT_TRUE(gen.is_object()) << "no generation '" << GetParam() << "' in the reference";
  const json& settings = gen["settings"];
  ASSERT_FALSE(settings.value("do_sample", false));
  ASSERT_TRUE(settings["early_stopping"].is_boolean()) << settings["early_stopping"].dump();
  const GenerationOptions options = OptionsFrom(settings);
  torch::NoGradGuard no_grad;
  const auto enc = c.model->Encode(c.pixels, c.text_ids, c.text_mask);
  const int64_t batch = c.pixels.size(0);
  auto stepper = c.model->MakeStepper(enc, options.num_beams);
  auto got = Generate(*stepper, batch, options);
  ASSERT_TRUE(got.ok()) << got.status();
  const auto want = gen["ids"].get<std::vector<std::vector<int64_t>>>();
  ASSERT_EQ(got->size(), want.size());
  int matching = 0;
  for (size_t b = 0; b < want.size(); ++b) {
    if ((*got)[b] == want[b]) {
      ++matching;
    } else {
      ADD_FAILURE() << GetParam() << ", input " << b << ":\n  ours         "
                    << absl::StrJoin((*got)[b], " ") << "\n  transformers "
                    << absl::StrJoin(want[b], " ");
    }
  }
  RecordProperty("matching_inputs", absl::StrCat(matching, "/", want.size()));
}

INSTANTIATE_TEST_SUITE_P(Settings, Florence2HfGeneration,
                         ::testing::Values("greedy", "beam3", "beam3_early_stopping"),
                         [](const auto& info) { return std::string(info.param); });

// The captioner builds its options from our config (captioner_service/florence_captioner.cc);
// transformers derives its generation config from the same config.json.
TEST(Florence2HfReference, ConfigGenerationIdsMatchTransformers) {
  Case c = LoadCase();
  ASSERT_NE(c.model, nullptr);
  const json& g = c.ref["generation_config"];
  const Florence2TextConfig& t = c.model->config().text;
  auto id_or_none = [&](const char* key) -> int64_t {
    return g.contains(key) && !g[key].is_null() ? g[key].get<int64_t>() : -1;
  };
  EXPECT_EQ(t.decoder_start_token_id, id_or_none("decoder_start_token_id"));
  EXPECT_EQ(t.eos_token_id, id_or_none("eos_token_id"));
  EXPECT_EQ(t.pad_token_id, id_or_none("pad_token_id"));
  EXPECT_EQ(t.bos_token_id, id_or_none("bos_token_id"));
  EXPECT_EQ(t.forced_bos_token_id.value_or(-1), id_or_none("forced_bos_token_id"));
  EXPECT_EQ(t.forced_eos_token_id.value_or(-1), id_or_none("forced_eos_token_id"));
}

}  // namespace
}  // namespace viper::models
