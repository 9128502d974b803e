#include "models/formats/hf_config.h"

#include <stdlib.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <string>

#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace viper::models {
namespace {

namespace fs = std::filesystem;
using ::testing::ElementsAre;
using ::testing::HasSubstr;

constexpr char kSource[] = "/ckpt/config.json";

// meta-llama/Llama-3.2-1B config.json, written from the published values.
constexpr char kLlama32_1B[] = R"({
  "architectures": ["LlamaForCausalLM"],
  "attention_bias": false,
  "attention_dropout": 0.0,
  "bos_token_id": 128000,
  "eos_token_id": 128001,
  "head_dim": 64,
  "hidden_act": "silu",
  "hidden_size": 2048,
  "initializer_range": 0.02,
  "intermediate_size": 8192,
  "max_position_embeddings": 131072,
  "mlp_bias": false,
  "model_type": "llama",
  "num_attention_heads": 32,
  "num_hidden_layers": 16,
  "num_key_value_heads": 8,
  "pretraining_tp": 1,
  "rms_norm_eps": 1e-05,
  "rope_scaling": {
    "factor": 32.0,
    "high_freq_factor": 4.0,
    "low_freq_factor": 1.0,
    "original_max_position_embeddings": 8192,
    "rope_type": "llama3"
  },
  "rope_theta": 500000.0,
  "tie_word_embeddings": true,
  "torch_dtype": "bfloat16",
  "transformers_version": "4.45.0.dev0",
  "use_cache": true,
  "vocab_size": 128256
})";

// mistralai/Mistral-7B-v0.1 config.json, written from the published values.
constexpr char kMistral7B[] = R"({
  "architectures": ["MistralForCausalLM"],
  "bos_token_id": 1,
  "eos_token_id": 2,
  "hidden_act": "silu",
  "hidden_size": 4096,
  "initializer_range": 0.02,
  "intermediate_size": 14336,
  "max_position_embeddings": 32768,
  "model_type": "mistral",
  "num_attention_heads": 32,
  "num_hidden_layers": 32,
  "num_key_value_heads": 8,
  "rms_norm_eps": 1e-05,
  "rope_theta": 10000.0,
  "sliding_window": 4096,
  "tie_word_embeddings": false,
  "torch_dtype": "bfloat16",
  "transformers_version": "4.34.0.dev0",
  "use_cache": true,
  "vocab_size": 32000
})";

// The Llama-3.2-1B text with one field replaced (or removed when value is empty).
std::string LlamaWith(const std::string& field, const std::string& value) {
  nlohmann::json j = nlohmann::json::parse(kLlama32_1B);
  if (value.empty()) {
    j.erase(field);
  } else {
    j[field] = nlohmann::json::parse(value);
  }
  return j.dump();
}

void ExpectSameConfig(const LlamaConfig& a, const LlamaConfig& b) {
  EXPECT_EQ(a.model_type, b.model_type);
  EXPECT_EQ(a.vocab_size, b.vocab_size);
  EXPECT_EQ(a.hidden_size, b.hidden_size);
  EXPECT_EQ(a.intermediate_size, b.intermediate_size);
  EXPECT_EQ(a.num_hidden_layers, b.num_hidden_layers);
  EXPECT_EQ(a.num_attention_heads, b.num_attention_heads);
  EXPECT_EQ(a.num_key_value_heads, b.num_key_value_heads);
  EXPECT_EQ(a.head_dim, b.head_dim);
  EXPECT_EQ(a.max_position_embeddings, b.max_position_embeddings);
  EXPECT_DOUBLE_EQ(a.rms_norm_eps, b.rms_norm_eps);
  EXPECT_DOUBLE_EQ(a.rope_theta, b.rope_theta);
  ASSERT_EQ(a.rope_scaling.has_value(), b.rope_scaling.has_value());
  if (a.rope_scaling.has_value()) {
    EXPECT_EQ(a.rope_scaling->rope_type, b.rope_scaling->rope_type);
    EXPECT_DOUBLE_EQ(a.rope_scaling->factor, b.rope_scaling->factor);
    if (a.rope_scaling->rope_type == "llama3") {
      EXPECT_DOUBLE_EQ(a.rope_scaling->low_freq_factor, b.rope_scaling->low_freq_factor);
      EXPECT_DOUBLE_EQ(a.rope_scaling->high_freq_factor, b.rope_scaling->high_freq_factor);
      EXPECT_EQ(a.rope_scaling->original_max_position_embeddings,
                b.rope_scaling->original_max_position_embeddings);
    }
  }
  EXPECT_EQ(a.tie_word_embeddings, b.tie_word_embeddings);
  EXPECT_EQ(a.sliding_window, b.sliding_window);
  EXPECT_EQ(a.bos_token_id, b.bos_token_id);
  EXPECT_EQ(a.eos_token_ids, b.eos_token_ids);
  EXPECT_EQ(a.pad_token_id, b.pad_token_id);
  EXPECT_EQ(a.torch_dtype, b.torch_dtype);
}

TEST(HfConfigTest, ParsesLlama32_1B) {
  auto config = ParseLlamaConfig(kLlama32_1B, kSource);
  ASSERT_TRUE(config.ok()) << config.status();
  EXPECT_EQ(config->model_type, "llama");
  EXPECT_EQ(config->vocab_size, 128256);
  EXPECT_EQ(config->hidden_size, 2048);
  EXPECT_EQ(config->intermediate_size, 8192);
  EXPECT_EQ(config->num_hidden_layers, 16);
  EXPECT_EQ(config->num_attention_heads, 32);
  EXPECT_EQ(config->num_key_value_heads, 8);
  EXPECT_EQ(config->num_kv_groups(), 4);
  EXPECT_EQ(config->head_dim, 64);
  EXPECT_EQ(config->max_position_embeddings, 131072);
  EXPECT_DOUBLE_EQ(config->rms_norm_eps, 1e-5);
  EXPECT_DOUBLE_EQ(config->rope_theta, 500000.0);
  ASSERT_TRUE(config->rope_scaling.has_value());
  EXPECT_EQ(config->rope_scaling->rope_type, "llama3");
  EXPECT_DOUBLE_EQ(config->rope_scaling->factor, 32.0);
  EXPECT_DOUBLE_EQ(config->rope_scaling->low_freq_factor, 1.0);
  EXPECT_DOUBLE_EQ(config->rope_scaling->high_freq_factor, 4.0);
  EXPECT_EQ(config->rope_scaling->original_max_position_embeddings, 8192);
  EXPECT_TRUE(config->tie_word_embeddings);
  EXPECT_FALSE(config->sliding_window.has_value());
  EXPECT_EQ(config->bos_token_id, 128000);
  EXPECT_THAT(config->eos_token_ids, ElementsAre(128001));
  EXPECT_FALSE(config->pad_token_id.has_value());
  EXPECT_EQ(config->torch_dtype, "bfloat16");
  ExpectSameConfig(*config, Llama32_1BShape());
}

TEST(HfConfigTest, ParsesMistral7B) {
  auto config = ParseLlamaConfig(kMistral7B, kSource);
  ASSERT_TRUE(config.ok()) << config.status();
  EXPECT_EQ(config->model_type, "mistral");
  EXPECT_EQ(config->head_dim, 128);  // derived: 4096 / 32
  EXPECT_EQ(config->num_key_value_heads, 8);
  EXPECT_EQ(config->intermediate_size, 14336);
  EXPECT_EQ(config->sliding_window, 4096);
  EXPECT_DOUBLE_EQ(config->rope_theta, 10000.0);
  EXPECT_FALSE(config->rope_scaling.has_value());
  EXPECT_FALSE(config->tie_word_embeddings);
  EXPECT_EQ(config->bos_token_id, 1);
  EXPECT_THAT(config->eos_token_ids, ElementsAre(2));
  ExpectSameConfig(*config, Mistral7BShape());
}

TEST(HfConfigTest, EosListDefaultsAndNulls) {
  // Llama-3.2-1B-Instruct lists three end tokens.
  auto instruct = ParseLlamaConfig(LlamaWith("eos_token_id", "[128001, 128008, 128009]"), kSource);
  ASSERT_TRUE(instruct.ok()) << instruct.status();
  EXPECT_THAT(instruct->eos_token_ids, ElementsAre(128001, 128008, 128009));

  // Mistral v0.2 style: no window, θ 1e6; kv heads and head_dim absent → defaults.
  nlohmann::json j = nlohmann::json::parse(kMistral7B);
  j["sliding_window"] = nullptr;
  j["rope_theta"] = 1000000.0;
  j.erase("num_key_value_heads");
  j.erase("tie_word_embeddings");
  j["head_dim"] = nullptr;
  auto v2 = ParseLlamaConfig(j.dump(), kSource);
  ASSERT_TRUE(v2.ok()) << v2.status();
  EXPECT_FALSE(v2->sliding_window.has_value());
  EXPECT_DOUBLE_EQ(v2->rope_theta, 1e6);
  EXPECT_EQ(v2->num_key_value_heads, 32);
  EXPECT_EQ(v2->head_dim, 128);
  EXPECT_FALSE(v2->tie_word_embeddings);

  auto no_theta = ParseLlamaConfig(LlamaWith("rope_theta", ""), kSource);
  ASSERT_TRUE(no_theta.ok()) << no_theta.status();
  EXPECT_DOUBLE_EQ(no_theta->rope_theta, 10000.0);
  auto no_scaling = ParseLlamaConfig(LlamaWith("rope_scaling", "null"), kSource);
  ASSERT_TRUE(no_scaling.ok()) << no_scaling.status();
  EXPECT_FALSE(no_scaling->rope_scaling.has_value());
}

TEST(HfConfigTest, RopeScalingVariants) {
  auto linear =
      ParseLlamaConfig(LlamaWith("rope_scaling", R"({"type":"linear","factor":2.0})"), kSource);
  ASSERT_TRUE(linear.ok()) << linear.status();
  EXPECT_EQ(linear->rope_scaling->rope_type, "linear");
  EXPECT_DOUBLE_EQ(linear->rope_scaling->factor, 2.0);
  auto defaulted =
      ParseLlamaConfig(LlamaWith("rope_scaling", R"({"rope_type":"default"})"), kSource);
  ASSERT_TRUE(defaulted.ok()) << defaulted.status();
  EXPECT_FALSE(defaulted->rope_scaling.has_value());

  auto yarn =
      ParseLlamaConfig(LlamaWith("rope_scaling", R"({"rope_type":"yarn","factor":4})"), kSource);
  ASSERT_FALSE(yarn.ok());
  EXPECT_EQ(yarn.status().code(), absl::StatusCode::kUnimplemented);
  EXPECT_THAT(yarn.status().message(), HasSubstr("rope_scaling.rope_type 'yarn'"));
  EXPECT_THAT(yarn.status().message(), HasSubstr(kSource));

  auto no_factor = ParseLlamaConfig(
      LlamaWith("rope_scaling", R"({"rope_type":"llama3","low_freq_factor":1,"high_freq_factor":4,)"
                                R"("original_max_position_embeddings":8192})"),
      kSource);
  ASSERT_FALSE(no_factor.ok());
  EXPECT_THAT(no_factor.status().message(),
              HasSubstr("missing field 'rope_scaling.factor' in /ckpt/config.json"));

  auto inverted = ParseLlamaConfig(
      LlamaWith("rope_scaling",
                R"({"rope_type":"llama3","factor":8,"low_freq_factor":4,"high_freq_factor":1,)"
                R"("original_max_position_embeddings":8192})"),
      kSource);
  ASSERT_FALSE(inverted.ok());
  EXPECT_THAT(inverted.status().message(), HasSubstr("high_freq_factor"));

  // transformers 5 layout: rope_parameters instead of rope_theta + rope_scaling.
  nlohmann::json j = nlohmann::json::parse(kLlama32_1B);
  nlohmann::json params = j["rope_scaling"];
  params["rope_theta"] = 500000.0;
  j.erase("rope_scaling");
  j.erase("rope_theta");
  j.erase("torch_dtype");
  j["dtype"] = "bfloat16";
  j["rope_parameters"] = params;
  auto v5 = ParseLlamaConfig(j.dump(), kSource);
  ASSERT_TRUE(v5.ok()) << v5.status();
  ExpectSameConfig(*v5, Llama32_1BShape());
}

TEST(HfConfigTest, UnknownModelType) {
  auto config = ParseLlamaConfig(LlamaWith("model_type", R"("gpt2")"), kSource);
  ASSERT_FALSE(config.ok());
  EXPECT_EQ(config.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(config.status().message(),
              HasSubstr("unknown model_type 'gpt2' in /ckpt/config.json"));
  auto missing = ParseLlamaConfig(LlamaWith("model_type", ""), kSource);
  ASSERT_FALSE(missing.ok());
  EXPECT_THAT(missing.status().message(), HasSubstr("missing field 'model_type'"));
}

TEST(HfConfigTest, MissingAndMistypedFieldsAreNamed) {
  for (const char* field : {"vocab_size", "hidden_size", "intermediate_size", "num_hidden_layers",
                            "num_attention_heads", "max_position_embeddings", "rms_norm_eps"}) {
    auto config = ParseLlamaConfig(LlamaWith(field, ""), kSource);
    ASSERT_FALSE(config.ok()) << field;
    EXPECT_EQ(config.status().message(),
              std::string("missing field '") + field + "' in /ckpt/config.json");
  }
  auto text = ParseLlamaConfig(LlamaWith("hidden_size", R"("2048")"), kSource);
  ASSERT_FALSE(text.ok());
  EXPECT_THAT(text.status().message(),
              HasSubstr("field 'hidden_size' in /ckpt/config.json must be an integer"));
  auto fractional = ParseLlamaConfig(LlamaWith("vocab_size", "128256.5"), kSource);
  ASSERT_FALSE(fractional.ok());
  EXPECT_THAT(fractional.status().message(), HasSubstr("vocab_size"));
  auto tie = ParseLlamaConfig(LlamaWith("tie_word_embeddings", "1"), kSource);
  ASSERT_FALSE(tie.ok());
  EXPECT_THAT(tie.status().message(), HasSubstr("tie_word_embeddings"));
  auto eos = ParseLlamaConfig(LlamaWith("eos_token_id", R"([1, "x"])"), kSource);
  ASSERT_FALSE(eos.ok());
  EXPECT_THAT(eos.status().message(), HasSubstr("eos_token_id"));
  auto not_json = ParseLlamaConfig("{", kSource);
  ASSERT_FALSE(not_json.ok());
  EXPECT_THAT(not_json.status().message(), HasSubstr("/ckpt/config.json is not valid JSON"));
  auto not_object = ParseLlamaConfig("[]", kSource);
  ASSERT_FALSE(not_object.ok());
  EXPECT_THAT(not_object.status().message(), HasSubstr("not a JSON object"));
}

TEST(HfConfigTest, HeadDivisibility) {
  nlohmann::json j = nlohmann::json::parse(kMistral7B);
  j["hidden_size"] = 4100;  // not a multiple of 32 heads, no head_dim given
  auto uneven = ParseLlamaConfig(j.dump(), kSource);
  ASSERT_FALSE(uneven.ok());
  EXPECT_THAT(uneven.status().message(),
              HasSubstr("hidden_size 4100 in /ckpt/config.json is not divisible by "
                        "num_attention_heads 32"));
  j["head_dim"] = 128;  // an explicit head_dim makes it legal
  EXPECT_TRUE(ParseLlamaConfig(j.dump(), kSource).ok());

  auto kv = ParseLlamaConfig(LlamaWith("num_key_value_heads", "5"), kSource);
  ASSERT_FALSE(kv.ok());
  EXPECT_THAT(kv.status().message(),
              HasSubstr("num_attention_heads 32 in /ckpt/config.json is not divisible by "
                        "num_key_value_heads 5"));
  auto odd = ParseLlamaConfig(LlamaWith("head_dim", "63"), kSource);
  ASSERT_FALSE(odd.ok());
  EXPECT_THAT(odd.status().message(), HasSubstr("head_dim 63"));
  auto zero_heads = ParseLlamaConfig(LlamaWith("num_attention_heads", "0"), kSource);
  ASSERT_FALSE(zero_heads.ok());
  EXPECT_THAT(zero_heads.status().message(), HasSubstr("num_attention_heads"));
  auto negative = ParseLlamaConfig(LlamaWith("num_hidden_layers", "-2"), kSource);
  ASSERT_FALSE(negative.ok());
  EXPECT_THAT(negative.status().message(), HasSubstr("num_hidden_layers in /ckpt/config.json "
                                                     "must be positive, got -2"));
  auto eps = ParseLlamaConfig(LlamaWith("rms_norm_eps", "0"), kSource);
  ASSERT_FALSE(eps.ok());
  EXPECT_THAT(eps.status().message(), HasSubstr("rms_norm_eps"));
  auto eos = ParseLlamaConfig(LlamaWith("eos_token_id", "128256"), kSource);
  ASSERT_FALSE(eos.ok());
  EXPECT_THAT(eos.status().message(), HasSubstr("eos_token_id 128256"));
  auto window = ParseLlamaConfig(LlamaWith("sliding_window", "0"), kSource);
  ASSERT_FALSE(window.ok());
  EXPECT_THAT(window.status().message(), HasSubstr("sliding_window"));
}

TEST(HfConfigTest, UnsupportedFeaturesAreUnimplemented) {
  for (const char* field : {"attention_bias", "mlp_bias"}) {
    auto config = ParseLlamaConfig(LlamaWith(field, "true"), kSource);
    ASSERT_FALSE(config.ok()) << field;
    EXPECT_EQ(config.status().code(), absl::StatusCode::kUnimplemented);
    EXPECT_THAT(config.status().message(), HasSubstr(field));
    EXPECT_THAT(config.status().message(), HasSubstr(kSource));
  }
  auto act = ParseLlamaConfig(LlamaWith("hidden_act", R"("gelu")"), kSource);
  ASSERT_FALSE(act.ok());
  EXPECT_EQ(act.status().code(), absl::StatusCode::kUnimplemented);
  EXPECT_THAT(act.status().message(), HasSubstr("hidden_act 'gelu'"));
  EXPECT_TRUE(ParseLlamaConfig(LlamaWith("attention_bias", "null"), kSource).ok());
}

class HfConfigFileTest : public ::testing::Test {
 protected:
  void SetUp() override {
    std::string pattern = ::testing::TempDir() + "hf_config_test_XXXXXX";
    ASSERT_NE(::mkdtemp(pattern.data()), nullptr);
    dir_ = pattern;
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  std::string Path(const std::string& name) const { return (fs::path(dir_) / name).string(); }
  std::string dir_;
};

TEST_F(HfConfigFileTest, WriteThenLoadRoundTrips) {
  LlamaConfig with_pad = TinyLlamaConfig(64, 32, 2, 4, 2, 48);
  with_pad.pad_token_id = 0;
  with_pad.eos_token_ids = {2, 3};
  LlamaConfig linear = TinyLlamaConfig(64, 32, 2, 4, 4, 48);
  linear.rope_scaling = RopeScaling{"linear", 2.0};
  LlamaConfig windowed = Mistral7BShape();
  windowed.sliding_window.reset();
  for (const LlamaConfig& original :
       {Llama32_1BShape(), Mistral7BShape(), TinyLlamaConfig(64, 32, 2, 4, 2, 48), with_pad, linear,
        windowed}) {
    SCOPED_TRACE(original.model_type + " " + std::to_string(original.hidden_size));
    const std::string path = Path("config.json");
    ASSERT_TRUE(WriteLlamaConfig(original, path).ok());
    EXPECT_FALSE(fs::exists(path + ".tmp"));
    auto loaded = LoadLlamaConfig(dir_);  // the folder form
    ASSERT_TRUE(loaded.ok()) << loaded.status();
    ExpectSameConfig(*loaded, original);
  }
}

TEST_F(HfConfigFileTest, WrittenJsonHasWhatTransformersNeeds) {
  const nlohmann::json llama = nlohmann::json::parse(LlamaConfigToJson(Llama32_1BShape()));
  EXPECT_EQ(llama["architectures"], nlohmann::json::array({"LlamaForCausalLM"}));
  EXPECT_EQ(llama["model_type"], "llama");
  EXPECT_TRUE(llama["transformers_version"].is_string());
  EXPECT_EQ(llama["eos_token_id"], 128001);  // a single id stays an int
  EXPECT_EQ(llama["rope_scaling"]["rope_type"], "llama3");
  EXPECT_EQ(llama["tie_word_embeddings"], true);
  EXPECT_EQ(llama["attention_bias"], false);
  EXPECT_EQ(llama["hidden_act"], "silu");
  EXPECT_EQ(llama["torch_dtype"], "bfloat16");
  const nlohmann::json mistral = nlohmann::json::parse(LlamaConfigToJson(Mistral7BShape()));
  EXPECT_EQ(mistral["architectures"], nlohmann::json::array({"MistralForCausalLM"}));
  EXPECT_EQ(mistral["sliding_window"], 4096);
  EXPECT_EQ(mistral["head_dim"], 128);
  LlamaConfig linear = TinyLlamaConfig(64, 32, 2, 4, 4, 48);
  linear.rope_scaling = RopeScaling{"linear", 2.0};
  const nlohmann::json scaled = nlohmann::json::parse(LlamaConfigToJson(linear));
  // Old transformers require exactly {type, factor} here.
  EXPECT_EQ(scaled["rope_scaling"], nlohmann::json({{"type", "linear"}, {"factor", 2.0}}));
}

TEST_F(HfConfigFileTest, WriteRejectsInvalidConfigs) {
  LlamaConfig bad = TinyLlamaConfig(64, 32, 2, 4, 3, 48);  // 4 heads, 3 KV heads
  const std::string path = Path("config.json");
  absl::Status status = WriteLlamaConfig(bad, path);
  ASSERT_FALSE(status.ok());
  EXPECT_THAT(status.message(), HasSubstr("num_key_value_heads 3"));
  EXPECT_THAT(status.message(), HasSubstr(path));
  EXPECT_FALSE(fs::exists(path));
  LlamaConfig other = TinyLlamaConfig(64, 32, 2, 4, 2, 48);
  other.model_type = "qwen2";
  EXPECT_THAT(WriteLlamaConfig(other, path).message(), HasSubstr("unknown model_type 'qwen2'"));
}

TEST_F(HfConfigFileTest, LoadErrorsNameThePath) {
  auto missing = LoadLlamaConfig(dir_);
  ASSERT_FALSE(missing.ok());
  EXPECT_EQ(missing.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(missing.status().message(), HasSubstr(Path("config.json")));
  {
    std::ofstream out(Path("config.json"));
    out << "{\"model_type\": \"llama\",";
  }
  auto broken = LoadLlamaConfig(Path("config.json"));
  ASSERT_FALSE(broken.ok());
  EXPECT_THAT(broken.status().message(), HasSubstr(Path("config.json") + " is not valid JSON"));
}

TEST(HfConfigTest, FactoriesAreValid) {
  EXPECT_TRUE(ValidateLlamaConfig(Llama32_1BShape(), "Llama32_1BShape").ok());
  EXPECT_TRUE(ValidateLlamaConfig(Mistral7BShape(), "Mistral7BShape").ok());
  const LlamaConfig tiny = TinyLlamaConfig(100, 64, 3, 8, 2, 128);
  EXPECT_TRUE(ValidateLlamaConfig(tiny, "tiny").ok());
  EXPECT_EQ(tiny.head_dim, 8);
  EXPECT_EQ(tiny.num_kv_groups(), 4);
  EXPECT_EQ(Mistral7BShape().head_dim, 128);
  EXPECT_EQ(Llama32_1BShape().head_dim, 64);
}

}  // namespace
}  // namespace viper::models
