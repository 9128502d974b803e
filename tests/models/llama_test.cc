#include "models/lm/llama.h"

#include <filesystem>

#include "gtest/gtest.h"
#include "models/formats/safetensors.h"
#include "test_models.h"

namespace viper::models {
namespace {

using testing::EnableRandomLora;
using testing::TempDir;
using testing::TinyConfig;

torch::Tensor Ids(std::vector<int64_t> v) { return torch::tensor(v, torch::kInt64).unsqueeze(0); }

torch::Tensor FullLogits(LlamaModelImpl& m, const torch::Tensor& ids) {
  const int64_t T = ids.size(1);
  auto pos = torch::arange(T, torch::kInt64).unsqueeze(0);
  auto valid = torch::ones({1, T}, torch::kBool);
  return m.Logits(m.Forward(m.Embed(ids), pos, valid, nullptr, nullptr));
}

class LlamaTest : public ::testing::TestWithParam<bool> {};

TEST_P(LlamaTest, KvCachedDecodingEqualsFullRecomputation) {
  auto m = LlamaModelImpl::Random(TinyConfig(/*sliding_window=*/GetParam()), 1);
  EnableRandomLora(*m, 2);
  torch::NoGradGuard no_grad;
  auto ids = Ids({1, 5, 9, 33, 2, 7, 40, 41, 3, 11, 12});
  auto full = FullLogits(*m, ids);
  // Prefix of 4, then one token at a time against the growing cache.
  KVCache cache;
  const int64_t P = 4;
  m->Forward(m->Embed(ids.narrow(1, 0, P)), torch::arange(P, torch::kInt64).unsqueeze(0), torch::ones({1, P}, torch::kBool),
             nullptr, &cache);
  for (int64_t t = P; t < ids.size(1); ++t) {
    KVCache step;
    auto h = m->Forward(m->Embed(ids.narrow(1, t, 1)), torch::full({1, 1}, t, torch::kInt64),
                        torch::ones({1, 1}, torch::kBool), &cache, &step);
    cache.Append(step);
    auto diff = (m->Logits(h)[0][0] - full[0][t]).abs().max().item<double>();
    EXPECT_LT(diff, 1e-4) << "position " << t;
  }
}

TEST_P(LlamaTest, PaddingDoesNotChangeRealTokens) {
  auto m = LlamaModelImpl::Random(TinyConfig(GetParam()), 3);
  torch::NoGradGuard no_grad;
  auto a = Ids({4, 8, 15, 16, 23, 42});
  auto alone = FullLogits(*m, a);
  // Batch with a longer row; `a` right-padded.
  auto ids = torch::tensor({4, 8, 15, 16, 23, 42, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9}, torch::kInt64).view({2, 9});
  auto valid = torch::ones({2, 9}, torch::kBool);
  valid[0].narrow(0, 6, 3).fill_(false);
  auto pos = torch::arange(9, torch::kInt64).unsqueeze(0).expand({2, 9});
  auto batched = m->Logits(m->Forward(m->Embed(ids), pos, valid, nullptr, nullptr));
  EXPECT_LT((batched[0].narrow(0, 0, 6) - alone[0]).abs().max().item<double>(), 1e-5);
}

INSTANTIATE_TEST_SUITE_P(LlamaAndMistral, LlamaTest, ::testing::Bool());

TEST(LlamaModelTest, SavedFolderLoadsWithSameOutputs) {
  for (bool tied : {false, true}) {
    auto m = LlamaModelImpl::Random(TinyConfig(false, tied), 5);
    const std::string dir = TempDir(tied ? "llama_tied" : "llama");
    ASSERT_TRUE(m->SaveFolder(dir).ok());
    EXPECT_TRUE(std::filesystem::exists(dir + "/config.json"));
    auto loaded = LlamaModelImpl::FromFolder(dir);
    ASSERT_TRUE(loaded.ok()) << loaded.status();
    torch::NoGradGuard no_grad;
    auto ids = Ids({3, 1, 4, 1, 5, 9, 2, 6});
    EXPECT_EQ((FullLogits(*m, ids) - FullLogits(**loaded, ids)).abs().max().item<double>(), 0.0);
    auto file = SafetensorsFile::Open(dir + "/model.safetensors");
    ASSERT_TRUE(file.ok());
    EXPECT_EQ((*file)->Has("lm_head.weight"), !tied);
    EXPECT_TRUE((*file)->Has("model.layers.1.self_attn.k_proj.weight"));
    EXPECT_TRUE((*file)->Has("model.layers.0.mlp.gate_proj.weight"));
  }
}

TEST(LlamaModelTest, MissingOrMisshapenTensorIsNamed) {
  auto m = LlamaModelImpl::Random(TinyConfig(), 6);
  const std::string dir = TempDir("llama_bad");
  ASSERT_TRUE(m->SaveFolder(dir).ok());
  // Rewrite the weights without one tensor, then with one of the wrong shape.
  auto file = SafetensorsFile::Open(dir + "/model.safetensors");
  std::vector<std::pair<std::string, torch::Tensor>> tensors;
  for (const auto& n : (*file)->names()) {
    if (n != "model.layers.1.mlp.up_proj.weight") tensors.push_back({n, (*file)->Get(n)->clone()});
  }
  file->reset();
  ASSERT_TRUE(WriteSafetensors(dir + "/model.safetensors", tensors).ok());
  auto r = LlamaModelImpl::FromFolder(dir);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("model.layers.1.mlp.up_proj.weight"), std::string::npos) << r.status();
  tensors.push_back({"model.layers.1.mlp.up_proj.weight", torch::zeros({3, 3})});
  ASSERT_TRUE(WriteSafetensors(dir + "/model.safetensors", tensors).ok());
  r = LlamaModelImpl::FromFolder(dir);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("shape"), std::string::npos) << r.status();
  EXPECT_FALSE(LlamaModelImpl::FromFolder("/no/such/model").ok());
}

TEST(LlamaModelTest, MergedLoraGivesSameOutputsAndUnmergeRestores) {
  auto m = LlamaModelImpl::Random(TinyConfig(), 7);
  torch::NoGradGuard no_grad;
  auto ids = Ids({10, 20, 30, 40, 50});
  auto base = FullLogits(*m, ids);
  EnableRandomLora(*m, 8);
  auto adapted = FullLogits(*m, ids);
  EXPECT_GT((adapted - base).abs().max().item<double>(), 1e-3) << "LoRA must change the outputs";
  m->MergeLora();
  EXPECT_LT((FullLogits(*m, ids) - adapted).abs().max().item<double>(), 1e-5);
  m->UnmergeLora();
  EXPECT_LT((FullLogits(*m, ids) - adapted).abs().max().item<double>(), 1e-5);
}

TEST(LlamaModelTest, Llama3RopeScalingChangesFrequencies) {
  LlamaConfig c = TinyConfig();
  c.rope_theta = 500000;
  RotaryEmbedding plain(c);
  c.rope_scaling = RopeScaling{"llama3", 32.0, 1.0, 4.0, 64};
  RotaryEmbedding scaled(c);
  // The highest frequency (short wavelength) is kept, the lowest is divided by the factor.
  EXPECT_FLOAT_EQ(scaled.inv_freq()[0].item<float>(), plain.inv_freq()[0].item<float>());
  EXPECT_NEAR(scaled.inv_freq()[-1].item<float>() * 32, plain.inv_freq()[-1].item<float>(), 1e-9);
}

}  // namespace
}  // namespace viper::models
