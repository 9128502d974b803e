// The runtime against the Python implementations it reimplements: small random models written by
// transformers / PEFT (tools/hf-reference/make_reference.py, run by scripts/test.sh before ctest),
// loaded through the real loaders, and compared with what transformers, PEFT and Captum computed
// on them (CPU, float32). Bars: |Δ logit| and |Δ log-prob| <= 1e-4, IG within 1e-4 relative.
// scripts/gpu_check.sh runs the same tests on a GPU with VIPER_HF_REFERENCE_DEVICE=cuda and
// VIPER_HF_REFERENCE_DTYPE=float32|bfloat16 (bfloat16 gets sanity bars; the recorded maxima are
// the figures).
#include <torch/torch.h>
#include <unistd.h>

#include <cctype>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <numeric>
#include <sstream>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "gtest/gtest.h"
#include "models/lm/action_scorer.h"
#include "models/core/device.h"
#include "models/florence2/florence2.h"
#include "models/florence2/florence2_config.h"
#include "models/formats/hf_config.h"
#include "models/attribution/integrated_gradients.h"
#include "models/lm/llama.h"
#include "models/lm/lora.h"
#include "models/lm/peft_adapter.h"
#include "models/tokenizers/tokenizer.h"
#include "models/lm/value_head.h"
#include "nlohmann/json.hpp"
#include "tests/models/hf_reference_io.h"

namespace viper::models {
namespace {

using json = nlohmann::json;
using hf_reference::MaxAbsDiff;
using hf_reference::ReferenceDir;
using hf_reference::SourceDir;
using hf_reference::ToTensor;
namespace fs = std::filesystem;

torch::Device TestDevice() {
  const char* name = std::getenv("VIPER_HF_REFERENCE_DEVICE");
  auto device = ParseDevice(name != nullptr ? name : "cpu");
  return device.ok() ? *device : torch::Device(torch::kCPU);
}

torch::ScalarType TestDtype() {
  const char* name = std::getenv("VIPER_HF_REFERENCE_DTYPE");
  auto dtype = ParseDtype(name != nullptr ? name : "float32");
  return dtype.ok() ? *dtype : torch::kFloat32;
}

const double kLogitBar = TestDtype() == torch::kFloat32 ? 1e-4 : 0.5;
const double kIgRelativeBar = TestDtype() == torch::kFloat32 ? 1e-4 : 0.2;

// Fails (never skips) when the reference has not been generated.
json ReadReference(const std::string& path) {
  std::ifstream in(path);
  if (!in) {
    ADD_FAILURE() << "missing " << path << "; generate it with: .venv/bin/python "
                  << "tools/hf-reference/make_reference.py build/hf_reference";
    return json();
  }
  std::stringstream s;
  s << in.rdbuf();
  return json::parse(s.str());
}

json ToJson(const torch::Tensor& t) {
  const torch::Tensor c = t.to(torch::kCPU, torch::kFloat64).contiguous();
  if (c.dim() == 1) {
    return json(std::vector<double>(c.data_ptr<double>(), c.data_ptr<double>() + c.numel()));
  }
  json rows = json::array();
  for (int64_t i = 0; i < c.size(0); ++i) rows.push_back(ToJson(c[i]));
  return rows;
}

torch::Tensor Ids(const json& ids) {
  return torch::tensor(ids.get<std::vector<int64_t>>(), torch::kInt64)
      .unsqueeze(0)
      .to(TestDevice());
}

torch::Tensor SequenceLogits(LlamaModelImpl& model, const json& ids) {
  torch::NoGradGuard no_grad;
  const torch::Tensor x = Ids(ids);
  const int64_t T = x.size(1);
  const torch::Tensor pos = torch::arange(T, x.options()).unsqueeze(0);
  const torch::Tensor valid = torch::ones({1, T}, x.options().dtype(torch::kBool));
  return model.Logits(model.Forward(model.Embed(x), pos, valid, nullptr, nullptr))[0];
}

std::vector<ScoringRequest> Requests(const json& ref) {
  std::vector<ScoringRequest> batch;
  for (size_t b = 0; b < ref["prompts"].size(); ++b) {
    ScoringRequest r;
    r.prompt = ref["prompts"][b].get<std::vector<int32_t>>();
    r.candidates = ref["candidates"][b].get<std::vector<std::vector<int32_t>>>();
    batch.push_back(std::move(r));
  }
  return batch;
}

// Max |Δ| between the scorer's scores and the reference's (sum or mean) over all candidates.
double ScoreDiff(const ActionScorer& scorer, const json& ref, const char* key, ScoringMode mode) {
  torch::NoGradGuard no_grad;
  auto out = scorer.Score(Requests(ref), mode);
  EXPECT_TRUE(out.ok()) << out.status();
  if (!out.ok()) return INFINITY;
  double worst = 0;
  for (size_t b = 0; b < ref[key].size(); ++b) {
    const torch::Tensor want = ToTensor(ref[key][b]);
    const torch::Tensor got = out->scores[b].slice(0, 0, want.size(0));
    worst = std::max(worst, MaxAbsDiff(got, want));
  }
  return worst;
}

// Every comparison of a causal-LM case: logits of the sequences, and the scorer's sum and
// token-mean log-probs in all three modes.
void ExpectMatchesReference(const std::shared_ptr<LlamaModelImpl>& model, const json& ref,
                            ValueHead head = ValueHead(nullptr)) {
  for (size_t s = 0; s < ref["sequences"].size(); ++s) {
    const double d =
        MaxAbsDiff(SequenceLogits(*model, ref["sequences"][s]), ToTensor(ref["logits"][s]));
    ::testing::Test::RecordProperty(absl::StrCat("max_logit_diff_", s), absl::StrCat(d));
    EXPECT_LE(d, kLogitBar) << "sequence " << s << " of " << ref["sequences"][s].size()
                            << " tokens";
  }
  for (auto [mode, mode_name] :
       {std::pair{ScoringMode::kTrie, "trie"}, std::pair{ScoringMode::kShared, "shared"},
        std::pair{ScoringMode::kNaive, "naive"}}) {
    const double sum =
        ScoreDiff(ActionScorer(model, head, ScoreNormalisation::kSum), ref, "sum", mode);
    const double mean =
        ScoreDiff(ActionScorer(model, head, ScoreNormalisation::kTokenMean), ref, "mean", mode);
    ::testing::Test::RecordProperty(absl::StrCat("max_sum_logprob_diff_", mode_name),
                                    absl::StrCat(sum));
    ::testing::Test::RecordProperty(absl::StrCat("max_mean_logprob_diff_", mode_name),
                                    absl::StrCat(mean));
    EXPECT_LE(sum, kLogitBar) << mode_name << " mode, summed log-probs";
    EXPECT_LE(mean, kLogitBar) << mode_name << " mode, token-mean log-probs";
  }
}

class BaseModelReference : public ::testing::TestWithParam<const char*> {};

TEST_P(BaseModelReference, LogitsAndCandidateLogProbsMatchTransformers) {
  const std::string dir = absl::StrCat(ReferenceDir(), "/", GetParam());
  const json ref = ReadReference(dir + "/reference.json");
  ASSERT_FALSE(ref.is_null());
  auto model = LlamaModelImpl::FromFolder(dir, TestDevice(), TestDtype());
  ASSERT_TRUE(model.ok()) << model.status();
  ExpectMatchesReference(*model, ref);
}

INSTANTIATE_TEST_SUITE_P(Models, BaseModelReference,
                         ::testing::Values("llama_tied", "llama3_untied", "mistral_sw"),
                         [](const auto& info) { return std::string(info.param); });

// The features each case exists for are really in the files transformers wrote.
TEST(HfReferenceConfigs, CasesCarryTheirFeatures) {
  auto tied = LoadLlamaConfig(ReferenceDir() + "/llama_tied");
  ASSERT_TRUE(tied.ok()) << tied.status();
  EXPECT_TRUE(tied->tie_word_embeddings);
  EXPECT_LT(tied->num_key_value_heads, tied->num_attention_heads);
  auto llama3 = LoadLlamaConfig(ReferenceDir() + "/llama3_untied");
  ASSERT_TRUE(llama3.ok()) << llama3.status();
  EXPECT_FALSE(llama3->tie_word_embeddings);
  ASSERT_TRUE(llama3->rope_scaling.has_value());
  EXPECT_EQ(llama3->rope_scaling->rope_type, "llama3");
  EXPECT_EQ(llama3->rope_theta, 500000.0);
  auto mistral = LoadLlamaConfig(ReferenceDir() + "/mistral_sw");
  ASSERT_TRUE(mistral.ok()) << mistral.status();
  EXPECT_EQ(mistral->model_type, "mistral");
  ASSERT_TRUE(mistral->sliding_window.has_value());
  EXPECT_EQ(*mistral->sliding_window, 8);
}

struct LoraCase {
  std::shared_ptr<LlamaModelImpl> model;
  ValueHead head{nullptr};
  json ref;
};

LoraCase LoadLoraCase() {
  LoraCase c;
  const std::string dir = ReferenceDir() + "/llama_lora";
  c.ref = ReadReference(dir + "/reference.json");
  if (c.ref.is_null()) return c;
  auto model = LlamaModelImpl::FromFolder(dir + "/base", TestDevice(), TestDtype());
  EXPECT_TRUE(model.ok()) << model.status();
  if (!model.ok()) return c;
  absl::Status loaded = LoadAdapter(model->get(), dir + "/adapter");
  EXPECT_TRUE(loaded.ok()) << loaded;
  if (!loaded.ok()) return c;
  c.model = *model;
  c.head = ValueHead(64, 32);
  absl::Status head = c.head->Load(dir + "/value_head.safetensors");
  EXPECT_TRUE(head.ok()) << head;
  c.head->to(TestDevice(), TestDtype());
  return c;
}

TEST(PeftReference, AdapterSavedByPeftGivesPeftsNumbers) {
  LoraCase c = LoadLoraCase();
  ASSERT_NE(c.model, nullptr);
  EXPECT_EQ(c.model->lora_options().r, 4);
  EXPECT_DOUBLE_EQ(c.model->lora_options().scaling(), 2.0);  // alpha 8 / r 4
  ExpectMatchesReference(c.model, c.ref, c.head);
}

TEST(PeftReference, ValueHeadMatchesTorch) {
  LoraCase c = LoadLoraCase();
  ASSERT_NE(c.model, nullptr);
  torch::NoGradGuard no_grad;
  auto out = ActionScorer(c.model, c.head, ScoreNormalisation::kSum).Score(Requests(c.ref));
  ASSERT_TRUE(out.ok()) << out.status();
  const double d = MaxAbsDiff(out->values, ToTensor(c.ref["values"]));
  RecordProperty("max_value_diff", absl::StrCat(d));
  EXPECT_LE(d, kLogitBar);
}

// Captum's IntegratedGradients (Gauss-Legendre, 50 steps, zero baseline) of a candidate's summed
// token log-prob w.r.t. the prompt embeddings, against ours through ScoreEmbedded.
TEST(CaptumReference, IntegratedGradientsOfACandidateLogProb) {
  LoraCase c = LoadLoraCase();
  ASSERT_NE(c.model, nullptr);
  const json& ig = c.ref["ig"];
  const int prompt = ig["prompt"].get<int>(), candidate = ig["candidate"].get<int>();
  const ScoringRequest request = Requests(c.ref)[prompt];
  auto scorer =
      std::make_shared<ActionScorer>(c.model, ValueHead(nullptr), ScoreNormalisation::kSum);
  const torch::Tensor embeds = c.model->Embed(Ids(c.ref["prompts"][prompt]))[0].detach();  // [L, H]
  BatchedScalarFunction f = [&](const torch::Tensor& x) {
    std::vector<ScoringRequest> batch(x.size(0), request);
    auto out = scorer->ScoreEmbedded(x, batch);
    EXPECT_TRUE(out.ok()) << out.status();
    return out.ok() ? out->scores.select(1, candidate) : torch::Tensor();
  };
  auto method = ParseIgMethod(ig["method"].get<std::string>());
  ASSERT_TRUE(method.ok());
  auto result = IntegratedGradients(f, embeds, torch::zeros_like(embeds),
                                    {.n_steps = ig["n_steps"].get<int>(), .method = *method});
  ASSERT_TRUE(result.ok()) << result.status();
  const torch::Tensor want = ToTensor(ig["attribution"]);
  const double relative = MaxAbsDiff(result->attribution, want) / want.abs().max().item<double>();
  RecordProperty("ig_max_relative_diff", absl::StrCat(relative));
  EXPECT_LE(relative, kIgRelativeBar);
  EXPECT_NEAR(result->f_input, ig["f_input"].get<double>(), kLogitBar);
  EXPECT_NEAR(result->f_baseline, ig["f_baseline"].get<double>(), kLogitBar);
  // Captum's convergence delta is sum(attr) - (F(x) - F(x')), our completeness gap.
  EXPECT_NEAR(result->completeness_gap, ig["delta"].get<double>(), 1e-3);
}

// The other way round: an adapter written by SaveAdapter (what BC and PPO checkpoints hold) and a
// base folder written by SaveFolder (Policy::SaveBase) load in PEFT and transformers
// (tools/hf-reference/check_roundtrip.py) and give our logits.
TEST(PeftRoundTrip, WhatWeWriteLoadsInTransformersAndPeftWithOurLogits) {
  const json ref = ReadReference(ReferenceDir() + "/llama_lora/reference.json");
  ASSERT_FALSE(ref.is_null());
  auto model = LlamaModelImpl::FromFolder(ReferenceDir() + "/llama_lora/base");
  ASSERT_TRUE(model.ok()) << model.status();
  const fs::path dir = fs::path(::testing::TempDir()) / absl::StrCat("viper_roundtrip_", getpid());
  fs::remove_all(dir);
  const std::string policy_dir = (dir / "policy").string(),
                    adapter_dir = (dir / "adapter").string();
  ASSERT_TRUE((*model)->SaveFolder(policy_dir).ok());
  json expected = {{"sequences", ref["sequences"]}};
  for (const json& s : ref["sequences"]) {
    expected["base_logits"].push_back(ToJson(SequenceLogits(**model, s)));
  }
  LoraOptions lora;
  lora.r = 4;
  lora.alpha = 8;
  lora.dropout = 0;
  (*model)->EnableLora(lora);
  torch::manual_seed(5);
  {
    torch::NoGradGuard no_grad;
    for (auto& [name, t] : (*model)->LoraTensors()) t.normal_(0, 0.2);  // B too: not a no-op
  }
  ASSERT_TRUE(SaveAdapter(**model, adapter_dir, policy_dir).ok());
  for (const json& s : ref["sequences"]) {
    expected["adapted_logits"].push_back(ToJson(SequenceLogits(**model, s)));
  }
  const std::string expected_path = (dir / "expected.json").string();
  const std::string result_path = (dir / "result.json").string();
  std::ofstream(expected_path) << expected.dump();
  const std::string command =
      absl::StrCat(VIPER_PYTHON, " ", SourceDir(),
                   "/tools/hf-reference/check_roundtrip.py --policy ", policy_dir, " --adapter ",
                   adapter_dir, " --expected ", expected_path, " --out ", result_path);
  ASSERT_EQ(std::system(command.c_str()), 0) << command;
  const json result = ReadReference(result_path);
  ASSERT_FALSE(result.is_null());
  EXPECT_EQ(result["policy_class"], "LlamaForCausalLM");
  EXPECT_EQ(result["peft_r"], 4);
  EXPECT_EQ(result["peft_lora_alpha"].get<double>(), 8.0);
  EXPECT_EQ(result["peft_target_modules"], json::array({"k_proj", "o_proj", "q_proj", "v_proj"}));
  RecordProperty("policy_max_logit_diff", result["policy_max_logit_diff"].dump());
  RecordProperty("peft_max_logit_diff", result["peft_max_logit_diff"].dump());
  EXPECT_LE(result["policy_max_logit_diff"].get<double>(), kLogitBar);
  EXPECT_LE(result["peft_max_logit_diff"].get<double>(), kLogitBar);
  fs::remove_all(dir);
}

// The paper's real shapes, without weights: our loader on the config.json transformers writes
// gives transformers' tensor names, shapes and parameter count, one by one.
class RealShapes : public ::testing::TestWithParam<const char*> {};

TEST_P(RealShapes, TensorNamesShapesAndCountMatchTransformers) {
  const std::string dir = absl::StrCat(ReferenceDir(), "/shapes/", GetParam());
  const json ref = ReadReference(dir + "/reference.json");
  ASSERT_FALSE(ref.is_null());
  auto config = LoadLlamaConfig(dir);
  ASSERT_TRUE(config.ok()) << config.status();
  std::map<std::string, std::vector<int64_t>> ours;
  for (const auto& [name, shape] : LlamaTensorShapes(*config)) ours[name] = shape;
  std::map<std::string, std::vector<int64_t>> theirs;
  for (const json& t : ref["tensors"]) {
    theirs[t[0].get<std::string>()] = t[1].get<std::vector<int64_t>>();
  }
  // A tied model's state dict also lists lm_head.weight (the same tensor); files omit it.
  if (ref["tied"].get<bool>()) theirs.erase("lm_head.weight");
  for (const auto& [name, shape] : theirs) {
    auto it = ours.find(name);
    if (it == ours.end()) {
      ADD_FAILURE() << "transformers has " << name << ", our loader does not";
      continue;
    }
    EXPECT_EQ(it->second, shape) << name;
  }
  for (const auto& [name, shape] : ours) {
    EXPECT_TRUE(theirs.count(name)) << "our loader expects " << name << ", transformers has none";
  }
  int64_t count = 0;
  for (const auto& [name, shape] : ours) {
    count += std::accumulate(shape.begin(), shape.end(), int64_t{1}, std::multiplies<>());
  }
  EXPECT_EQ(count, ref["parameters"].get<int64_t>());
  RecordProperty("parameters", absl::StrCat(count));
}

// Florence-2-base's config.json as transformers writes it, through our loader: the tensors our
// native layout reads are the ones a meta-device Florence2ForConditionalGeneration saves.
TEST(RealShapes, Florence2BaseTensorNamesAndShapesMatchTransformers) {
  const std::string dir = ReferenceDir() + "/shapes/florence-2-base";
  const json ref = ReadReference(dir + "/reference.json");
  ASSERT_FALSE(ref.is_null());
  auto config = LoadFlorence2Config(dir);
  ASSERT_TRUE(config.ok()) << config.status();
  std::map<std::string, std::vector<int64_t>> ours, theirs;
  for (const auto& [name, shape] : Florence2TensorShapes(*config)) ours[name] = shape;
  for (const json& t : ref["tensors"]) {
    theirs[t[0].get<std::string>()] = t[1].get<std::vector<int64_t>>();
  }
  for (const auto& [name, shape] : theirs) {
    auto it = ours.find(name);
    if (it == ours.end()) {
      ADD_FAILURE() << "transformers saves " << name << ", our loader does not read it";
      continue;
    }
    EXPECT_EQ(it->second, shape) << name;
  }
  int64_t count = 0;
  for (const auto& [name, shape] : ours) {
    EXPECT_TRUE(theirs.count(name)) << "our loader expects " << name << ", transformers has none";
    count += std::accumulate(shape.begin(), shape.end(), int64_t{1}, std::multiplies<>());
  }
  EXPECT_EQ(count, ref["parameters"].get<int64_t>());
  RecordProperty("tensors", absl::StrCat(ours.size()));
  RecordProperty("elements", absl::StrCat(count));
}

INSTANTIATE_TEST_SUITE_P(Shapes, RealShapes, ::testing::Values("mistral-7b-v0.1", "llama-3.2-1b"),
                         [](const auto& info) {
                           std::string n = info.param;
                           for (char& ch : n) ch = std::isalnum(ch) ? ch : '_';
                           return n;
                         });

// Mistral-7B-v0.1's tokenizer.json as transformers 5 writes it from the genuine tokenizer.model:
// our loader gives the ids of the `tokenizers` library on the same file for every fixture string.
// (That file itself differs from sentencepiece on strings with a leading space, which its Metaspace
// pre-tokenizer does not double; the count is recorded, not asserted: it is transformers' choice.)
TEST(RealShapes, MistralTokenizerJsonWrittenByTransformersMatchesTokenizers) {
  const std::string dir = ReferenceDir() + "/shapes/mistral-7b-v0.1";
  const json ref = ReadReference(dir + "/tokenizer_reference.json");
  ASSERT_FALSE(ref.is_null());
  auto tok = LoadTokenizer(dir + "/tokenizer.json");
  ASSERT_TRUE(tok.ok()) << tok.status();
  EXPECT_EQ((*tok)->vocab_size(), 32000);
  int failures = 0;
  for (const json& c : ref["cases"]) {
    const std::string text = c["text"].get<std::string>();
    const auto got = (*tok)->Encode(text, true);
    if (got != c["ids"].get<std::vector<int32_t>>() && ++failures <= 5) {
      ADD_FAILURE() << json(text).dump() << "\n  expected " << c["ids"].dump() << "\n  got      "
                    << json(got).dump();
    }
  }
  EXPECT_GE(ref["cases"].size(), 300u);
  EXPECT_EQ(failures, 0) << "of " << ref["cases"].size();
  RecordProperty("strings", absl::StrCat(ref["cases"].size()));
  RecordProperty("hf_file_differs_from_sentencepiece", ref["differ_from_sentencepiece"].dump());
}

}  // namespace
}  // namespace viper::models
