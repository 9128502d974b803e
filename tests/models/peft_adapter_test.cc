#include "models/lm/peft_adapter.h"

#include <fstream>

#include "gtest/gtest.h"
#include "models/formats/safetensors.h"
#include "nlohmann/json.hpp"
#include "test_models.h"

namespace viper::models {
namespace {

using testing::EnableRandomLora;
using testing::TempDir;
using testing::TinyConfig;

torch::Tensor Logits(LlamaModelImpl& m) {
  auto ids = torch::tensor({5, 6, 7, 8, 9}, torch::kInt64).unsqueeze(0);
  return m.Logits(m.Forward(m.Embed(ids), torch::arange(5, torch::kInt64).unsqueeze(0), torch::ones({1, 5}, torch::kBool),
                            nullptr, nullptr));
}

TEST(PeftAdapterTest, RoundTripGivesIdenticalOutputs) {
  auto a = LlamaModelImpl::Random(TinyConfig(), 1);
  EnableRandomLora(*a, 2);
  const std::string dir = TempDir("peft");
  ASSERT_TRUE(SaveAdapter(*a, dir, "tiny-llama").ok());
  auto b = LlamaModelImpl::Random(TinyConfig(), 1);  // same base
  ASSERT_TRUE(LoadAdapter(b.get(), dir).ok());
  torch::NoGradGuard no_grad;
  EXPECT_EQ((Logits(*a) - Logits(*b)).abs().max().item<double>(), 0.0);
}

TEST(PeftAdapterTest, FilesUsePeftNamesAndFields) {
  auto m = LlamaModelImpl::Random(TinyConfig(), 3);
  LoraOptions o;
  o.target_modules = {"q_proj", "v_proj"};
  EnableRandomLora(*m, 4, o);
  const std::string dir = TempDir("peft_names");
  ASSERT_TRUE(SaveAdapter(*m, dir, "org/base").ok());
  std::ifstream in(dir + "/adapter_config.json");
  auto j = nlohmann::json::parse(in);
  EXPECT_EQ(j["peft_type"], "LORA");
  EXPECT_EQ(j["task_type"], "CAUSAL_LM");
  EXPECT_EQ(j["r"], 4);
  EXPECT_EQ(j["lora_alpha"], 8.0);
  EXPECT_EQ(j["base_model_name_or_path"], "org/base");
  EXPECT_EQ(j["bias"], "none");
  EXPECT_EQ(j["use_rslora"], false);
  EXPECT_EQ(j["target_modules"], nlohmann::json({"q_proj", "v_proj"}));
  auto f = SafetensorsFile::Open(dir + "/adapter_model.safetensors");
  ASSERT_TRUE(f.ok());
  EXPECT_EQ((*f)->names().size(), 2u * 2u * 2u);  // layers x modules x {A, B}
  auto a = (*f)->Get("base_model.model.model.layers.1.self_attn.v_proj.lora_A.weight");
  ASSERT_TRUE(a.ok());
  EXPECT_EQ(a->sizes(), (std::vector<int64_t>{4, 64}));
  auto b = (*f)->Get("base_model.model.model.layers.0.self_attn.q_proj.lora_B.weight");
  ASSERT_TRUE(b.ok());
  EXPECT_EQ(b->sizes(), (std::vector<int64_t>{64, 4}));
}

TEST(PeftAdapterTest, BadAdaptersAreNamed) {
  auto m = LlamaModelImpl::Random(TinyConfig(), 5);
  EnableRandomLora(*m, 6);
  const std::string dir = TempDir("peft_bad");
  ASSERT_TRUE(SaveAdapter(*m, dir, "x").ok());
  auto write_config = [&](const std::string& text) {
    std::ofstream(dir + "/adapter_config.json") << text;
  };
  auto fresh = [] { return LlamaModelImpl::Random(TinyConfig(), 5); };
  write_config(R"({"peft_type": "PREFIX_TUNING"})");
  auto s = LoadAdapter(fresh().get(), dir);
  EXPECT_NE(s.message().find("peft_type"), std::string::npos) << s;
  write_config(R"({"peft_type": "LORA", "r": 4, "lora_alpha": 8, "target_modules": ["q_proj", "warp_drive"]})");
  s = LoadAdapter(fresh().get(), dir);
  EXPECT_NE(s.message().find("warp_drive"), std::string::npos) << s;
  write_config("{not json");
  EXPECT_FALSE(LoadAdapter(fresh().get(), dir).ok());
  // Config says r = 8 but the tensors have r = 4.
  write_config(R"({"peft_type": "LORA", "r": 8, "lora_alpha": 8, "target_modules": ["q_proj", "k_proj", "v_proj", "o_proj"]})");
  s = LoadAdapter(fresh().get(), dir);
  EXPECT_NE(s.message().find("shape"), std::string::npos) << s;
  EXPECT_NE(s.message().find("adapter_model.safetensors"), std::string::npos) << s;
}

}  // namespace
}  // namespace viper::models
