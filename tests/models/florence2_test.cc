// Florence-2: config.json, the DaViT tower, the projector, the BART encoder-decoder, KV-cached
// stepping, and the native transformers folder layout (save, load, errors, original names).
#include "models/florence2/florence2.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <ATen/autocast_mode.h>

#include "absl/strings/str_cat.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "models/formats/safetensors.h"
#include "nlohmann/json.hpp"
#include "test_models.h"

namespace viper::models {
namespace {

using ::testing::HasSubstr;
using testing::TempDir;

using Model = std::shared_ptr<Florence2ModelImpl>;

double MaxDiff(const torch::Tensor& a, const torch::Tensor& b) {
  EXPECT_EQ(a.sizes(), b.sizes());
  if (a.sizes() != b.sizes()) return 1e9;
  return (a.to(torch::kFloat64) - b.to(torch::kFloat64)).abs().max().item<double>();
}

torch::Tensor RandomPixels(int64_t batch, int64_t h, int64_t w, uint64_t seed) {
  auto gen = at::detail::createCPUGenerator(seed);
  return at::normal(0.0, 1.0, {batch, 3, h, w}, gen);
}

torch::Tensor Ids(const std::vector<std::vector<int64_t>>& rows, int64_t pad = 1) {
  size_t width = 0;
  for (const auto& r : rows) width = std::max(width, r.size());
  auto out = torch::full({static_cast<int64_t>(rows.size()), static_cast<int64_t>(width)}, pad, torch::kInt64);
  for (size_t i = 0; i < rows.size(); ++i) {
    for (size_t j = 0; j < rows[i].size(); ++j) out[i][j] = rows[i][j];
  }
  return out;
}

torch::Tensor Mask(const std::vector<std::vector<int64_t>>& rows) {
  size_t width = 0;
  for (const auto& r : rows) width = std::max(width, r.size());
  auto out = torch::zeros({static_cast<int64_t>(rows.size()), static_cast<int64_t>(width)}, torch::kInt64);
  for (size_t i = 0; i < rows.size(); ++i) out[i].narrow(0, 0, rows[i].size()).fill_(1);
  return out;
}

Model TinyModel(uint64_t seed, int64_t window = 4) {
  return Florence2ModelImpl::Random(TinyFlorence2Config(96, 32, 2, 4, 64, window), seed);
}

void WriteText(const std::string& path, const std::string& text) {
  std::ofstream f(path);
  f << text;
}

std::string ReadText(const std::string& path) {
  std::ifstream f(path);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

// ------------------------------------------------------------------------------------------------
// Config.

TEST(Florence2ConfigTest, BaseValuesGive577TokensAt768) {
  Florence2Config c = Florence2BaseConfig();
  EXPECT_TRUE(ValidateFlorence2Config(c, "base").ok());
  EXPECT_EQ(c.FeatureSide(768), 24);
  EXPECT_EQ(c.NumImageTokens(768, 768), 577);
  EXPECT_EQ(c.vision.embed_dim, (std::vector<int64_t>{128, 256, 512, 1024}));
  EXPECT_EQ(c.vision.depths, (std::vector<int64_t>{1, 1, 9, 1}));
  EXPECT_EQ(c.text.d_model, 768);
  EXPECT_EQ(c.text.encoder_layers, 6);
  EXPECT_EQ(c.image_token_id, 51289);
  EXPECT_EQ(TinyFlorence2Config().NumImageTokens(768, 768), 577);
}

TEST(Florence2ConfigTest, WriteThenLoadRoundTrips) {
  const std::string dir = TempDir("f2_config_rt");
  Florence2Config c = TinyFlorence2Config(120, 48, 3, 6, 80, 7);
  c.vision.qkv_bias = false;
  c.vision.patch_prenorm = {false, false, true, true};
  c.text.scale_embedding = true;
  ASSERT_TRUE(WriteFlorence2Config(c, dir + "/config.json").ok());
  auto j = nlohmann::json::parse(ReadText(dir + "/config.json"));
  EXPECT_EQ(j["model_type"], "florence2");
  EXPECT_EQ(j["architectures"][0], "Florence2ForConditionalGeneration");
  EXPECT_EQ(j["vision_config"]["model_type"], "florence_vision");
  EXPECT_EQ(j["text_config"]["model_type"], "bart");
  auto loaded = LoadFlorence2Config(dir);
  ASSERT_TRUE(loaded.ok()) << loaded.status();
  EXPECT_EQ(loaded->vision.embed_dim, c.vision.embed_dim);
  EXPECT_EQ(loaded->vision.num_heads, c.vision.num_heads);
  EXPECT_EQ(loaded->vision.num_groups, c.vision.num_groups);
  EXPECT_EQ(loaded->vision.patch_prenorm, c.vision.patch_prenorm);
  EXPECT_EQ(loaded->vision.window_size, 7);
  EXPECT_FALSE(loaded->vision.qkv_bias);
  EXPECT_EQ(loaded->vision.projection_dim, 48);
  EXPECT_EQ(loaded->text.vocab_size, 120);
  EXPECT_EQ(loaded->text.decoder_layers, 3);
  EXPECT_EQ(loaded->text.decoder_attention_heads, 6);
  EXPECT_EQ(loaded->text.encoder_ffn_dim, 80);
  EXPECT_TRUE(loaded->text.scale_embedding);
  EXPECT_EQ(loaded->text.forced_bos_token_id, std::optional<int64_t>(0));
  EXPECT_EQ(loaded->image_token_id, 119);
  std::filesystem::remove_all(dir);
}

// save_pretrained writes only fields that differ from the class defaults, nested ones included.
TEST(Florence2ConfigTest, AbsentFieldsTakeTransformersDefaults) {
  const std::string json = R"({
    "model_type": "florence2",
    "architectures": ["Florence2ForConditionalGeneration"],
    "vision_config": {"model_type": "florence_vision", "depths": [1, 1, 1, 1],
                      "embed_dim": [16, 32, 48, 64], "num_heads": [2, 2, 4, 4],
                      "num_groups": [2, 2, 4, 4], "projection_dim": 64, "window_size": 4},
    "text_config": {"model_type": "bart", "d_model": 64, "encoder_layers": 2, "decoder_layers": 2,
                    "encoder_attention_heads": 4, "decoder_attention_heads": 4,
                    "encoder_ffn_dim": 128, "decoder_ffn_dim": 128, "max_position_embeddings": 256}
  })";
  auto c = ParseFlorence2Config(json, "fixture/config.json");
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->vision.patch_size, (std::vector<int64_t>{7, 3, 3, 3}));
  EXPECT_EQ(c->vision.patch_stride, (std::vector<int64_t>{4, 2, 2, 2}));
  EXPECT_EQ(c->vision.max_position_embeddings, 50);
  EXPECT_EQ(c->vision.max_temporal_embeddings, 100);
  EXPECT_TRUE(c->vision.qkv_bias);
  EXPECT_EQ(c->text.vocab_size, 50265);  // BartConfig's default
  EXPECT_EQ(c->text.pad_token_id, 1);
  EXPECT_EQ(c->text.decoder_start_token_id, 2);
  EXPECT_EQ(c->text.forced_eos_token_id, std::optional<int64_t>(2));
  EXPECT_EQ(c->image_token_id, 51289);  // past the vocabulary: allowed, it is never embedded
  EXPECT_TRUE(c->tie_word_embeddings);
}

TEST(Florence2ConfigTest, OriginalRemoteCodeConfigIsRead) {
  const std::string json = R"({
    "model_type": "florence2",
    "vision_config": {"model_type": "davit", "dim_embed": [128, 256, 512, 1024], "depths": [1, 1, 9, 1],
                      "num_heads": [4, 8, 16, 32], "num_groups": [4, 8, 16, 32], "window_size": 12,
                      "projection_dim": 768,
                      "image_pos_embed": {"type": "learned_abs_2d", "max_pos_embeddings": 50},
                      "visual_temporal_embedding": {"type": "COSINE", "max_temporal_embeddings": 100}},
    "text_config": {"model_type": "florence2_language", "vocab_size": 51289, "d_model": 768,
                    "encoder_layers": 6, "decoder_layers": 6, "encoder_attention_heads": 12,
                    "decoder_attention_heads": 12, "encoder_ffn_dim": 3072, "decoder_ffn_dim": 3072}
  })";
  auto c = ParseFlorence2Config(json, "orig/config.json");
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->vision.embed_dim, (std::vector<int64_t>{128, 256, 512, 1024}));
  EXPECT_EQ(c->text.vocab_size, 51289);
  EXPECT_EQ(c->NumImageTokens(768, 768), 577);
}

TEST(Florence2ConfigTest, ErrorsNameFileAndField) {
  auto parse = [](const std::string& vision, const std::string& text) {
    return ParseFlorence2Config(absl::StrCat(R"({"model_type": "florence2", "vision_config": {)", vision,
                                             R"(}, "text_config": {)", text, "}}"),
                                "/models/f2/config.json");
  };
  const std::string ok_text = R"("d_model": 1024)";
  {
    auto c = parse(R"("num_heads": [4, 7, 16, 32])", ok_text);
    ASSERT_FALSE(c.ok());
    EXPECT_THAT(c.status().message(), HasSubstr("vision_config.num_heads[1]"));
    EXPECT_THAT(c.status().message(), HasSubstr("/models/f2/config.json"));
  }
  {
    auto c = parse(R"("depths": [1, 1, 9])", ok_text);
    ASSERT_FALSE(c.ok());
    EXPECT_THAT(c.status().message(), HasSubstr("vision_config.depths"));
  }
  {
    auto c = parse(R"("projection_dim": 768)", ok_text);
    ASSERT_FALSE(c.ok());
    EXPECT_THAT(c.status().message(), HasSubstr("vision_config.projection_dim"));
  }
  // Text-side errors: (text_config fields, the field the message must name).
  for (const auto& [text, field] : std::vector<std::pair<std::string, std::string>>{
           {R"("d_model": "big")", "text_config.d_model"},
           {R"("d_model": 1024, "decoder_attention_heads": 5)", "text_config.decoder_attention_heads"},
           {R"("d_model": 1024, "eos_token_id": 60000)", "text_config.eos_token_id"},
           {R"("d_model": 1024, "encoder_layers": -1)", "text_config.encoder_layers"},
           {R"("d_model": 1024, "decoder_layers": 0)", "text_config.decoder_layers"}}) {
    auto c = parse("", text);
    ASSERT_FALSE(c.ok()) << text;
    EXPECT_THAT(c.status().message(), HasSubstr(field));
  }
  {
    // BART without encoder layers is valid: the decoder attends to the embedded inputs.
    auto c = parse("", R"("d_model": 1024, "encoder_layers": 0)");
    ASSERT_TRUE(c.ok()) << c.status();
    EXPECT_EQ(c->text.encoder_layers, 0);
  }
  {
    auto c = parse(R"("activation_function": "relu")", ok_text);
    ASSERT_FALSE(c.ok());
    EXPECT_EQ(c.status().code(), absl::StatusCode::kUnimplemented);
  }
  auto wrong = ParseFlorence2Config(R"({"model_type": "llama"})", "x.json");
  ASSERT_FALSE(wrong.ok());
  EXPECT_THAT(wrong.status().message(), HasSubstr("model_type"));
  auto missing = LoadFlorence2Config("/nonexistent/florence2");
  EXPECT_FALSE(missing.ok());
}

// ------------------------------------------------------------------------------------------------
// DaViT.

TEST(DaViTTest, StageShapesAndTokenCountAt768) {
  auto m = TinyModel(1, /*window=*/12);
  torch::NoGradGuard no_grad;
  std::vector<DaViTFeatures> stages;
  auto tokens = m->EncodeImage(RandomPixels(1, 768, 768, 2), &stages);
  ASSERT_EQ(stages.size(), 4u);
  const int64_t sides[] = {192, 96, 48, 24};
  const int64_t dims[] = {8, 16, 24, 32};
  for (int s = 0; s < 4; ++s) {
    EXPECT_EQ(stages[s].height, sides[s]);
    EXPECT_EQ(stages[s].width, sides[s]);
    EXPECT_EQ(stages[s].tokens.sizes(), (c10::IntArrayRef{1, sides[s] * sides[s], dims[s]})) << "stage " << s;
  }
  EXPECT_EQ(tokens.sizes(), (c10::IntArrayRef{1, 577, 32}));
  EXPECT_TRUE(torch::isfinite(tokens).all().item<bool>());
}

TEST(DaViTTest, SizesNotDivisibleByTheWindowArePaddedThenCropped) {
  auto m = TinyModel(3, /*window=*/12);
  torch::NoGradGuard no_grad;
  std::vector<DaViTFeatures> stages;
  auto tokens = m->EncodeImage(RandomPixels(2, 200, 136, 4), &stages);
  // 200 -> 50 -> 25 -> 13 -> 7; 136 -> 34 -> 17 -> 9 -> 5: no stage is a multiple of 12.
  const int64_t h[] = {50, 25, 13, 7}, w[] = {34, 17, 9, 5};
  for (int s = 0; s < 4; ++s) {
    EXPECT_EQ(stages[s].height, h[s]);
    EXPECT_EQ(stages[s].width, w[s]);
    EXPECT_EQ(stages[s].tokens.size(1), h[s] * w[s]);
  }
  EXPECT_EQ(tokens.sizes(), (c10::IntArrayRef{2, 1 + 35, 32}));
  EXPECT_EQ(m->config().NumImageTokens(200, 136), 36);
  EXPECT_TRUE(torch::isfinite(tokens).all().item<bool>());
}

// Window attention written out window by window, zero-padded tokens taking part as keys (as in
// transformers, which pads after the LayerNorm and masks nothing).
torch::Tensor NaiveWindowAttention(const torch::Tensor& x, const torch::Tensor& qkv_w, const torch::Tensor& qkv_b,
                                   const torch::Tensor& proj_w, const torch::Tensor& proj_b, int64_t heads, int64_t win) {
  const int64_t B = x.size(0), H = x.size(1), W = x.size(2), C = x.size(3), hd = C / heads;
  const int64_t Hp = (H + win - 1) / win * win, Wp = (W + win - 1) / win * win;
  auto padded = torch::zeros({B, Hp, Wp, C}, x.options());
  padded.narrow(1, 0, H).narrow(2, 0, W).copy_(x);
  auto out = torch::zeros({B, H, W, C}, x.options());
  for (int64_t b = 0; b < B; ++b) {
    for (int64_t wi = 0; wi < Hp / win; ++wi) {
      for (int64_t wj = 0; wj < Wp / win; ++wj) {
        auto tokens = padded[b].narrow(0, wi * win, win).narrow(1, wj * win, win).reshape({win * win, C});
        auto qkv = torch::linear(tokens, qkv_w, qkv_b);
        std::vector<torch::Tensor> outs;
        for (int64_t h = 0; h < heads; ++h) {
          auto q = qkv.narrow(1, h * hd, hd), k = qkv.narrow(1, C + h * hd, hd), v = qkv.narrow(1, 2 * C + h * hd, hd);
          outs.push_back(torch::softmax(torch::matmul(q, k.t()) / std::sqrt(static_cast<double>(hd)), -1).matmul(v));
        }
        auto o = torch::linear(torch::cat(outs, 1), proj_w, proj_b).reshape({win, win, C});
        for (int64_t i = 0; i < win; ++i) {
          for (int64_t j = 0; j < win; ++j) {
            const int64_t r = wi * win + i, c = wj * win + j;
            if (r < H && c < W) out[b][r][c].copy_(o[i][j]);
          }
        }
      }
    }
  }
  return out.reshape({B, H * W, C});
}

TEST(DaViTTest, WindowAttentionMatchesWindowByWindowReference) {
  torch::manual_seed(5);
  const int64_t C = 12, heads = 3, win = 4;
  auto x = torch::randn({2, 7, 5, C});
  auto qkv_w = torch::randn({3 * C, C}) * 0.3, qkv_b = torch::randn({3 * C}) * 0.1;
  auto proj_w = torch::randn({C, C}) * 0.3, proj_b = torch::randn({C}) * 0.1;
  auto got = DaViTWindowAttention(x, qkv_w, qkv_b, proj_w, proj_b, heads, win);
  auto want = NaiveWindowAttention(x, qkv_w, qkv_b, proj_w, proj_b, heads, win);
  EXPECT_LT(MaxDiff(got, want), 1e-5);
  // Locality: changing a token in window (0, 0) leaves every other window unchanged.
  auto x2 = x.clone();
  x2[0][1][2] += 5.0;
  auto got2 = DaViTWindowAttention(x2, qkv_w, qkv_b, proj_w, proj_b, heads, win).reshape({2, 7, 5, C});
  auto before = got.reshape({2, 7, 5, C});
  EXPECT_GT(MaxDiff(got2[0].narrow(0, 0, 4).narrow(1, 0, 4), before[0].narrow(0, 0, 4).narrow(1, 0, 4)), 1e-3);
  EXPECT_LT(MaxDiff(got2[0].narrow(0, 4, 3), before[0].narrow(0, 4, 3)), 1e-6);
  EXPECT_LT(MaxDiff(got2[0].narrow(1, 4, 1), before[0].narrow(1, 4, 1)), 1e-6);
  EXPECT_LT(MaxDiff(got2[1], before[1]), 1e-6);
}

TEST(DaViTTest, ChannelAttentionMatchesTransposedFormulation) {
  torch::manual_seed(6);
  const int64_t B = 2, N = 10, C = 12, groups = 3;
  auto x = torch::randn({B, N, C});
  auto qkv_w = torch::randn({3 * C, C}) * 0.3, qkv_b = torch::randn({3 * C}) * 0.1;
  auto proj_w = torch::randn({C, C}) * 0.3, proj_b = torch::randn({C}) * 0.1;
  // The original DaViT code: q, k, v [B, g, N, C/g]; attention = (q·N^-0.5)ᵀ k over channels.
  auto qkv = torch::linear(x, qkv_w, qkv_b).reshape({B, N, 3, groups, C / groups}).permute({2, 0, 3, 1, 4});
  auto q = qkv[0] * std::pow(static_cast<double>(N), -0.5), k = qkv[1], v = qkv[2];
  auto attn = torch::softmax(torch::matmul(q.transpose(-1, -2), k), -1);
  auto o = torch::matmul(attn, v.transpose(-1, -2)).transpose(-1, -2);
  auto want = torch::linear(o.transpose(1, 2).reshape({B, N, C}), proj_w, proj_b);
  EXPECT_LT(MaxDiff(DaViTChannelAttention(x, qkv_w, qkv_b, proj_w, proj_b, groups), want), 1e-5);
}

// ------------------------------------------------------------------------------------------------
// Projector.

TEST(Florence2Test, TemporalTableIsInterleavedSinusoid) {
  auto t = Florence2TemporalTable(100, 16);
  EXPECT_EQ(t.sizes(), (c10::IntArrayRef{100, 16}));
  for (int64_t c = 0; c < 16; ++c) EXPECT_FLOAT_EQ(t[0][c].item<float>(), c % 2 == 0 ? 0.f : 1.f);
  const double p = 7, i = 3, freq = std::exp(-i * std::log(10000.0) / 8);
  EXPECT_NEAR(t[7][2 * 3].item<float>(), std::sin(p * freq), 1e-5);
  EXPECT_NEAR(t[7][2 * 3 + 1].item<float>(), std::cos(p * freq), 1e-5);
}

TEST(Florence2Test, ProjectorAddsColumnRowPositionsAndTemporalThenPoolsAndProjects) {
  auto m = TinyModel(7);
  torch::NoGradGuard no_grad;
  const int64_t h = 3, w = 2, C = 32;
  auto feats = torch::randn({1, h * w, C});
  auto got = m->ProjectImageFeatures({feats, h, w});
  std::map<std::string, torch::Tensor> named;
  for (auto& [n, t] : m->NamedTensors()) named[n] = t;
  const std::string mp = "model.multi_modal_projector.";
  auto row = named[mp + "image_position_embed.row_embeddings.weight"];
  auto col = named[mp + "image_position_embed.column_embeddings.weight"];
  auto temporal = named[mp + "visual_temporal_embed.pos_idx_to_embed"];
  std::vector<torch::Tensor> tokens;
  for (int64_t i = 0; i < h; ++i) {
    for (int64_t j = 0; j < w; ++j) tokens.push_back(feats[0][i * w + j] + torch::cat({col[j], row[i]}) + temporal[0]);
  }
  auto x = torch::stack(tokens);
  x = torch::cat({x.mean(0, true), x}, 0);
  x = torch::matmul(x, named[mp + "image_projection.weight"].t());
  auto want = torch::layer_norm(x, {32}, named[mp + "image_proj_norm.weight"], named[mp + "image_proj_norm.bias"], 1e-5);
  EXPECT_LT(MaxDiff(got[0], want), 1e-5);
}

// ------------------------------------------------------------------------------------------------
// Encoder-decoder.

TEST(Florence2Test, PaddedBatchEqualsOneAtATime) {
  auto m = TinyModel(8);
  torch::NoGradGuard no_grad;
  auto pixels = RandomPixels(2, 64, 64, 9);
  const std::vector<std::vector<int64_t>> prompts = {{0, 17, 23, 41, 9, 2}, {0, 33, 2}};
  auto batch = m->Encode(pixels, Ids(prompts), Mask(prompts));
  const std::vector<std::vector<int64_t>> decoder = {{2, 0, 55, 12, 7}, {2, 0, 19}};
  auto logits = m->DecodeLogits(Ids(decoder), Mask(decoder), batch);
  const int64_t n_img = m->config().NumImageTokens(64, 64);
  for (int64_t b = 0; b < 2; ++b) {
    auto alone = m->Encode(pixels.narrow(0, b, 1), Ids({prompts[b]}), {});
    const int64_t S = n_img + static_cast<int64_t>(prompts[b].size());
    EXPECT_LT(MaxDiff(batch.hidden[b].narrow(0, 0, S), alone.hidden[0]), 1e-5) << "row " << b;
    auto alone_logits = m->DecodeLogits(Ids({decoder[b]}), {}, alone);
    const int64_t U = static_cast<int64_t>(decoder[b].size());
    EXPECT_LT(MaxDiff(logits[b].narrow(0, 0, U), alone_logits[0]), 1e-5) << "row " << b;
  }
  // The padding really is masked: without the mask, row 1 changes.
  auto unmasked = m->Encode(pixels, Ids(prompts), {});
  EXPECT_GT(MaxDiff(unmasked.hidden[1].narrow(0, 0, n_img + 3), batch.hidden[1].narrow(0, 0, n_img + 3)), 1e-4);
}

// Stepping with the cache (including Reorder within and across inputs) gives the logits a full
// teacher-forced pass over each row's history gives.
TEST(Florence2Test, KvCachedSteppingEqualsFullRecomputation) {
  auto m = TinyModel(10);
  torch::NoGradGuard no_grad;
  auto pixels = RandomPixels(2, 64, 64, 11);
  const std::vector<std::vector<int64_t>> prompts = {{0, 17, 23, 41, 9, 2}, {0, 33, 2}};
  auto enc = m->Encode(pixels, Ids(prompts), Mask(prompts));
  const int64_t beams = 2, R = 4;
  auto stepper = m->MakeStepper(enc, beams);
  ASSERT_EQ(stepper->rows(), R);
  std::vector<std::vector<int64_t>> history(R, std::vector<int64_t>{2});
  std::vector<int64_t> input_of_row = {0, 0, 1, 1};
  auto gen = at::detail::createCPUGenerator(12);
  auto check = [&](const torch::Tensor& step_logits, int step) {
    auto idx = torch::tensor(input_of_row, torch::kInt64);
    Florence2ModelImpl::EncoderOutput rows_enc{enc.hidden.index_select(0, idx), enc.mask.index_select(0, idx)};
    auto full = m->DecodeLogits(Ids(history), {}, rows_enc);
    const int64_t last = static_cast<int64_t>(history[0].size()) - 1;
    EXPECT_LT(MaxDiff(step_logits, full.select(1, last)), 1e-4) << "step " << step;
  };
  int step = 0;
  auto run = [&](int n) {
    for (int i = 0; i < n; ++i, ++step) {
      std::vector<int64_t> last;
      for (auto& h : history) last.push_back(h.back());
      auto logits = stepper->Step(torch::tensor(last, torch::kInt64));
      ASSERT_EQ(logits.sizes(), (c10::IntArrayRef{R, 96}));
      check(logits, step);
      auto next = at::randint(3, 90, {R}, gen);
      for (int64_t r = 0; r < R; ++r) history[r].push_back(next[r].item<int64_t>());
    }
  };
  run(4);
  // Beam-style reorder inside each input's rows (cross keys/values untouched).
  std::vector<int64_t> order = {1, 1, 3, 2};
  auto apply = [&](const std::vector<int64_t>& o) {
    stepper->Reorder(torch::tensor(o, torch::kInt64));
    std::vector<std::vector<int64_t>> h;
    std::vector<int64_t> in;
    for (int64_t r : o) {
      h.push_back(history[r]);
      in.push_back(input_of_row[r]);
    }
    history = h;
    input_of_row = in;
  };
  apply(order);
  run(3);
  // Rows moving across inputs (and a changed row count).
  apply({2, 0, 3});
  ASSERT_EQ(stepper->rows(), 3);
  for (int i = 0; i < 3; ++i, ++step) {
    std::vector<int64_t> last;
    for (auto& h : history) last.push_back(h.back());
    auto logits = stepper->Step(torch::tensor(last, torch::kInt64));
    check(logits, step);
    for (auto& h : history) h.push_back(5 + i);
  }
}

TEST(Florence2Test, TeacherForcedLogProbIsSumOfTargetLogProbsAndDifferentiable) {
  auto m = TinyModel(13);
  auto pixels = RandomPixels(2, 64, 64, 14);
  const std::vector<std::vector<int64_t>> prompts = {{0, 17, 23, 2}, {0, 33, 2}};
  const std::vector<std::vector<int64_t>> targets = {{0, 50, 51, 52, 2}, {0, 60, 2}};
  auto target_ids = Ids(targets);
  auto target_mask = Mask(targets);
  {
    torch::NoGradGuard no_grad;
    auto got = m->TeacherForcedLogProb(pixels, Ids(prompts), target_ids, Mask(prompts), target_mask);
    ASSERT_EQ(got.sizes(), (c10::IntArrayRef{2}));
    auto enc = m->Encode(pixels, Ids(prompts), Mask(prompts));
    for (int64_t b = 0; b < 2; ++b) {
      std::vector<int64_t> dec = {2};
      dec.insert(dec.end(), targets[b].begin(), targets[b].end() - 1);
      Florence2ModelImpl::EncoderOutput one{enc.hidden.narrow(0, b, 1), enc.mask.narrow(0, b, 1)};
      auto logp = torch::log_softmax(m->DecodeLogits(Ids({dec}), {}, one)[0], -1);
      double want = 0;
      for (size_t u = 0; u < targets[b].size(); ++u) want += logp[u][targets[b][u]].item<double>();
      EXPECT_NEAR(got[b].item<double>(), want, 1e-4) << "row " << b;
    }
  }
  auto x = pixels.clone().requires_grad_(true);
  auto lp = m->TeacherForcedLogProb(x, Ids(prompts), target_ids, Mask(prompts), target_mask);
  lp.sum().backward();
  ASSERT_TRUE(x.grad().defined());
  EXPECT_TRUE(torch::isfinite(x.grad()).all().item<bool>());
  EXPECT_GT(x.grad().abs().sum().item<double>(), 0.0);
  // Weights stay frozen unless asked.
  for (const auto& p : m->parameters()) EXPECT_FALSE(p.requires_grad());
  m->SetTrainable(true);
  for (const auto& p : m->parameters()) EXPECT_TRUE(p.requires_grad());
}

// Generate() (models/generation.cc) driving the stepper: greedy equals a hand-written greedy loop per
// input (batched with padded prompts), and beam search's Reorder keeps the stepper consistent.
TEST(Florence2Test, GenerateDrivesTheStepper) {
  auto m = TinyModel(15);
  torch::NoGradGuard no_grad;
  auto pixels = RandomPixels(2, 64, 64, 16);
  const std::vector<std::vector<int64_t>> prompts = {{0, 17, 23, 41, 9, 2}, {0, 33, 2}};
  auto enc = m->Encode(pixels, Ids(prompts), Mask(prompts));
  GenerationOptions options;
  options.max_new_tokens = 8;
  options.eos_token_id = 2;
  options.forced_bos_token_id = 0;
  auto stepper = m->MakeStepper(enc, 1);
  auto greedy = Generate(*stepper, 2, options);
  ASSERT_TRUE(greedy.ok()) << greedy.status();
  ASSERT_EQ(greedy->size(), 2u);
  for (int64_t b = 0; b < 2; ++b) {
    auto alone = m->Encode(pixels.narrow(0, b, 1), Ids({prompts[b]}));
    auto s = m->MakeStepper(alone, 1);
    std::vector<int64_t> want;
    int64_t last = options.decoder_start_token_id;
    for (int i = 0; i < options.max_new_tokens; ++i) {
      auto logits = s->Step(torch::tensor({last}, torch::kInt64));
      last = i == 0 ? options.forced_bos_token_id : logits.argmax(-1).item<int64_t>();
      if (last == options.eos_token_id) break;
      want.push_back(last);
    }
    EXPECT_EQ((*greedy)[b], want) << "input " << b;
  }
  options.num_beams = 3;
  options.no_repeat_ngram_size = 3;
  auto beam_stepper = m->MakeStepper(enc, 3);
  auto beams = Generate(*beam_stepper, 2, options);
  ASSERT_TRUE(beams.ok()) << beams.status();
  ASSERT_EQ(beams->size(), 2u);
  for (const auto& seq : *beams) {
    ASSERT_FALSE(seq.empty());
    EXPECT_EQ(seq[0], 0);
  }
}

TEST(Florence2Test, LoadsInBFloat16CloseToFloat32) {
  const std::string dir = TempDir("f2_bf16");
  auto m = TinyModel(24);
  ASSERT_TRUE(m->SaveFolder(dir).ok());
  auto half = Florence2ModelImpl::FromFolder(dir, torch::kCPU, torch::kBFloat16);
  ASSERT_TRUE(half.ok()) << half.status();
  EXPECT_EQ((*half)->dtype(), torch::kBFloat16);
  torch::NoGradGuard no_grad;
  auto pixels = RandomPixels(1, 64, 64, 25);
  auto ids = Ids({{0, 17, 23, 2}});
  auto dec = Ids({{2, 0, 44, 45}});
  auto a = m->DecodeLogits(dec, {}, m->Encode(pixels, ids));
  auto b = (*half)->DecodeLogits(dec, {}, (*half)->Encode(pixels, ids));
  EXPECT_EQ(b.scalar_type(), torch::kBFloat16);
  EXPECT_LT(MaxDiff(a, b), 0.1 * a.abs().max().item<double>() + 0.05);
  std::filesystem::remove_all(dir);
}

// Float32 weights under CPU autocast (bf16 matmuls and convolutions, as the tiny captioner's
// trainer runs): layer norms see bfloat16 inputs with float32 weights, which they must cast.
TEST(Florence2Test, RunsUnderBFloat16AutocastCloseToFloat32AndDifferentiably) {
  auto m = TinyModel(26);
  m->SetTrainable(true);
  auto pixels = RandomPixels(2, 64, 64, 27);
  auto ids = Ids({{0, 17, 23, 2}, {0, 17, 23, 2}});
  auto dec = Ids({{2, 0, 44, 45}, {2, 0, 46, 2}});
  torch::Tensor a, b;
  {
    torch::NoGradGuard no_grad;
    a = m->DecodeLogits(dec, {}, m->Encode(pixels, ids));
  }
  at::autocast::set_autocast_cpu_dtype(at::kBFloat16);
  at::autocast::set_cpu_enabled(true);
  try {
    b = m->DecodeLogits(dec, {}, m->Encode(pixels, ids));
  } catch (const c10::Error& e) {
    at::autocast::set_cpu_enabled(false);
    FAIL() << e.what_without_backtrace();
  }
  at::autocast::set_cpu_enabled(false);
  at::autocast::clear_cache();
  EXPECT_EQ(b.scalar_type(), torch::kBFloat16);  // the output head ran in bf16
  EXPECT_LT(MaxDiff(a, b.to(torch::kFloat32)), 0.1 * a.abs().max().item<double>() + 0.05);
  b.to(torch::kFloat32).logsumexp(-1).sum().backward();
  for (const auto& p : m->parameters()) {
    if (!p.grad().defined()) continue;
    EXPECT_EQ(p.grad().scalar_type(), torch::kFloat32);  // float32 weights get float32 gradients
  }
  EXPECT_TRUE(m->parameters()[0].grad().defined());
}

// ------------------------------------------------------------------------------------------------
// Folders.

void ExpectSameOutputs(Florence2ModelImpl& a, Florence2ModelImpl& b, double tol = 0.0) {
  torch::NoGradGuard no_grad;
  auto pixels = RandomPixels(1, 64, 64, 21);
  auto ids = Ids({{0, 17, 23, 2}});
  auto ea = a.Encode(pixels, ids), eb = b.Encode(pixels, ids);
  EXPECT_LE(MaxDiff(ea.hidden, eb.hidden), tol);
  auto dec = Ids({{2, 0, 44, 45}});
  EXPECT_LE(MaxDiff(a.DecodeLogits(dec, {}, ea), b.DecodeLogits(dec, {}, eb)), tol);
}

TEST(Florence2Test, SaveFolderThenFromFolderGivesIdenticalOutputsInTheNativeLayout) {
  const std::string dir = TempDir("f2_save");
  auto m = TinyModel(20);
  ASSERT_TRUE(m->SaveFolder(dir).ok());
  auto file = SafetensorsFile::Open(dir + "/model.safetensors");
  ASSERT_TRUE(file.ok()) << file.status();
  EXPECT_EQ((*file)->metadata().at("format"), "pt");
  auto shape = [&](const std::string& n) {
    auto info = (*file)->Info(n);
    EXPECT_TRUE(info.ok()) << n;
    return info.ok() ? info->shape : std::vector<int64_t>{};
  };
  EXPECT_EQ(shape("model.multi_modal_projector.image_projection.weight"), (std::vector<int64_t>{32, 32}));
  EXPECT_EQ(shape("model.vision_tower.convs.0.conv.weight"), (std::vector<int64_t>{8, 3, 7, 7}));
  EXPECT_EQ(shape("model.vision_tower.convs.0.norm.weight"), (std::vector<int64_t>{8}));   // after the conv
  EXPECT_EQ(shape("model.vision_tower.convs.1.norm.weight"), (std::vector<int64_t>{8}));   // before the conv
  EXPECT_EQ(shape("model.vision_tower.blocks.2.0.spatial_block.window_attn.qkv.weight"), (std::vector<int64_t>{72, 24}));
  EXPECT_EQ(shape("model.vision_tower.blocks.3.0.channel_block.ffn.fc1.weight"), (std::vector<int64_t>{128, 32}));
  EXPECT_EQ(shape("model.multi_modal_projector.visual_temporal_embed.pos_idx_to_embed"), (std::vector<int64_t>{100, 32}));
  EXPECT_EQ(shape("model.language_model.shared.weight"), (std::vector<int64_t>{96, 32}));
  EXPECT_EQ(shape("model.language_model.encoder.embed_positions.weight"), (std::vector<int64_t>{1026, 32}));
  EXPECT_EQ(shape("model.language_model.decoder.layers.1.encoder_attn.out_proj.bias"), (std::vector<int64_t>{32}));
  EXPECT_FALSE((*file)->Has("lm_head.weight"));  // tied
  EXPECT_EQ((*file)->size(), Florence2TensorShapes(m->config()).size());
  auto loaded = Florence2ModelImpl::FromFolder(dir);
  ASSERT_TRUE(loaded.ok()) << loaded.status();
  ExpectSameOutputs(*m, **loaded);
  std::filesystem::remove_all(dir);
}

// Rewrites dir's model.safetensors from `tensors`.
void WriteTensors(const std::string& dir, const std::vector<std::pair<std::string, torch::Tensor>>& tensors) {
  std::vector<std::pair<std::string, torch::Tensor>> cpu;
  for (const auto& [n, t] : tensors) cpu.push_back({n, t.detach().contiguous()});
  ASSERT_TRUE(WriteSafetensors(dir + "/model.safetensors", cpu, {{"format", "pt"}}).ok());
}

TEST(Florence2Test, MissingOrMisshapenTensorIsNamed) {
  const std::string dir = TempDir("f2_errors");
  auto m = TinyModel(22);
  ASSERT_TRUE(m->SaveFolder(dir).ok());
  const auto all = m->NamedTensors();
  {
    std::vector<std::pair<std::string, torch::Tensor>> t;
    for (const auto& p : all) if (p.first != "model.language_model.decoder.layers.1.fc1.weight") t.push_back(p);
    WriteTensors(dir, t);
    auto r = Florence2ModelImpl::FromFolder(dir);
    ASSERT_FALSE(r.ok());
    EXPECT_THAT(r.status().message(), HasSubstr("model.language_model.decoder.layers.1.fc1.weight"));
    EXPECT_THAT(r.status().message(), HasSubstr(dir));
  }
  {
    auto t = all;
    for (auto& p : t) {
      if (p.first == "model.vision_tower.convs.2.norm.weight") p.second = torch::ones({17});
    }
    WriteTensors(dir, t);
    auto r = Florence2ModelImpl::FromFolder(dir);
    ASSERT_FALSE(r.ok());
    EXPECT_THAT(r.status().message(), HasSubstr("model.vision_tower.convs.2.norm.weight"));
    EXPECT_THAT(r.status().message(), HasSubstr("shape"));
  }
  {
    // The temporal table is a fixed buffer (recomputed when absent); the shared embedding may be
    // stored under a tied alias.
    std::vector<std::pair<std::string, torch::Tensor>> t;
    for (const auto& p : all) {
      if (p.first == "model.multi_modal_projector.visual_temporal_embed.pos_idx_to_embed") continue;
      if (p.first == "model.language_model.shared.weight") {
        t.push_back({"model.language_model.encoder.embed_tokens.weight", p.second});
        continue;
      }
      t.push_back(p);
    }
    WriteTensors(dir, t);
    auto r = Florence2ModelImpl::FromFolder(dir);
    ASSERT_TRUE(r.ok()) << r.status();
    ExpectSameOutputs(*m, **r, 1e-6);
  }
  std::filesystem::remove_all(dir);
}

TEST(Florence2Test, OriginalMicrosoftNamesLoadThroughTheNameMap) {
  EXPECT_EQ(Florence2OriginalName("model.vision_tower.convs.0.conv.weight"), "vision_tower.convs.0.proj.weight");
  EXPECT_EQ(Florence2OriginalName("model.vision_tower.blocks.2.3.spatial_block.conv1.weight"),
            "vision_tower.blocks.2.3.spatial_block.conv1.fn.dw.weight");
  EXPECT_EQ(Florence2OriginalName("model.vision_tower.blocks.2.3.spatial_block.norm1.bias"),
            "vision_tower.blocks.2.3.spatial_block.window_attn.norm.bias");
  EXPECT_EQ(Florence2OriginalName("model.vision_tower.blocks.0.0.channel_block.channel_attn.qkv.weight"),
            "vision_tower.blocks.0.0.channel_block.channel_attn.fn.qkv.weight");
  EXPECT_EQ(Florence2OriginalName("model.vision_tower.blocks.0.0.channel_block.norm2.weight"),
            "vision_tower.blocks.0.0.channel_block.ffn.norm.weight");
  EXPECT_EQ(Florence2OriginalName("model.vision_tower.blocks.0.0.channel_block.ffn.fc2.bias"),
            "vision_tower.blocks.0.0.channel_block.ffn.fn.net.fc2.bias");
  EXPECT_EQ(Florence2OriginalName("model.multi_modal_projector.image_projection.weight"), "image_projection");
  EXPECT_EQ(Florence2OriginalName("model.multi_modal_projector.image_position_embed.row_embeddings.weight"),
            "image_pos_embed.row_embeddings.weight");
  EXPECT_EQ(Florence2OriginalName("model.language_model.encoder.layers.0.fc1.weight"),
            "language_model.model.encoder.layers.0.fc1.weight");

  const std::string dir = TempDir("f2_original");
  auto m = TinyModel(23);
  ASSERT_TRUE(m->SaveFolder(dir).ok());
  std::vector<std::pair<std::string, torch::Tensor>> t;
  for (const auto& [n, x] : m->NamedTensors()) {
    t.push_back({Florence2OriginalName(n), n == "model.multi_modal_projector.image_projection.weight" ? x.t() : x});
  }
  // The original head carries a (zero) final_logits_bias.
  t.push_back({"language_model.final_logits_bias", torch::zeros({1, 96})});
  WriteTensors(dir, t);
  auto r = Florence2ModelImpl::FromFolder(dir);
  ASSERT_TRUE(r.ok()) << r.status();
  ExpectSameOutputs(*m, **r);
  std::filesystem::remove_all(dir);
}

// ------------------------------------------------------------------------------------------------
// Base size.

// Random weights at the published base shapes: build, save in the HF layout, load, encode one
// 768×768 image, five greedy decoder steps through the stepper. Prints the timings.
TEST(Florence2BaseTest, BaseSizedModelLoadsFromHfFolderAndCaptionsAnImage) {
  using Clock = std::chrono::steady_clock;
  auto seconds = [](Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double>(b - a).count(); };
  const std::string dir = TempDir("f2_base");
  auto t0 = Clock::now();
  int64_t params = 0;
  {
    auto m = Florence2ModelImpl::Random(Florence2BaseConfig(), 31);
    for (const auto& [n, t] : m->NamedTensors()) params += t.numel();
    ASSERT_TRUE(m->SaveFolder(dir).ok());
  }
  auto t1 = Clock::now();
  auto loaded = Florence2ModelImpl::FromFolder(dir);
  ASSERT_TRUE(loaded.ok()) << loaded.status();
  Model m = *loaded;
  auto t2 = Clock::now();
  torch::NoGradGuard no_grad;
  auto image = m->EncodeImage(RandomPixels(1, 768, 768, 32));
  auto t3 = Clock::now();
  EXPECT_EQ(image.sizes(), (c10::IntArrayRef{1, 577, 768}));
  // "<s>What does the image describe?</s>" (BART ids).
  auto prompt = Ids({{0, 2264, 473, 5, 2274, 6190, 116, 2}});
  auto enc = m->EncodeWithImageTokens(image, prompt);
  EXPECT_EQ(enc.hidden.sizes(), (c10::IntArrayRef{1, 585, 768}));
  auto t4 = Clock::now();
  auto stepper = m->MakeStepper(enc, 1);
  std::vector<int64_t> tokens = {m->config().text.decoder_start_token_id};
  for (int i = 0; i < 5; ++i) {
    auto logits = stepper->Step(torch::tensor({tokens.back()}, torch::kInt64));
    ASSERT_EQ(logits.sizes(), (c10::IntArrayRef{1, 51328}));
    ASSERT_TRUE(torch::isfinite(logits).all().item<bool>());
    tokens.push_back(logits.argmax(-1).item<int64_t>());
  }
  auto t5 = Clock::now();
  // The cached steps agree with one teacher-forced pass over the same tokens.
  auto full = m->DecodeLogits(torch::tensor(std::vector<int64_t>(tokens.begin(), tokens.end() - 1)).unsqueeze(0), {}, enc);
  EXPECT_EQ(full[0].argmax(-1).narrow(0, 4, 1).item<int64_t>(), tokens.back());
  std::printf("[florence2 base] %.1fM params; random init + SaveFolder %.1f s, FromFolder %.1f s, "
              "EncodeImage 768x768 %.1f s, text encoder %.1f s, 5 decoder steps %.2f s (threads %d)\n",
              params / 1e6, seconds(t0, t1), seconds(t1, t2), seconds(t2, t3), seconds(t3, t4), seconds(t4, t5),
              torch::get_num_threads());
  EXPECT_GT(params, 220'000'000);
  EXPECT_LT(params, 240'000'000);
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace viper::models
