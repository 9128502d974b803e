#include <chrono>
#include <fstream>
#include <iostream>

#include "absl/strings/str_format.h"
#include "bench/bench_commands.h"
#include "common/proc_stats.h"
#include "common/random.h"
#include "common/status_macros.h"
#include "learner/collective.h"
#include "models/lm/action_scorer.h"
#include "models/core/device.h"
#include "nlohmann/json.hpp"

namespace viper::bench {

using nlohmann::json;

namespace {

struct PpoUpdateBench {
  int steps = 0;  // samples in the update's batch
  int epochs = 1;
  int minibatch = 250;  // samples per optimiser step
  int microbatch = 8;   // samples per forward/backward (gradients accumulate)
  std::string backend;  // "" = no collective; gloo | nccl: one rank reduces through c10d
  int store_port = 29555;
};

// The work of one PPO update (PpoTrainer::Update) on synthetic samples: per epoch and minibatch,
// trie-mode scoring with autograd of every sample, a policy-gradient + value loss, backward,
// the gradients flattened and summed through the c10d collective (one rank), clip, Adam.
// Returns seconds per update and the backend's device.
absl::StatusOr<json> TimePpoUpdate(const models::ActionScorer& scorer, models::ValueHead head,
                                   const std::vector<models::ScoringRequest>& prompts,
                                   const PpoUpdateBench& b, torch::Device device) {
  std::unique_ptr<learner::Collective> collective;
  if (!b.backend.empty()) {
    VIPER_ASSIGN_OR_RETURN(auto backend, learner::ParseCollectiveBackend(b.backend));
    VIPER_ASSIGN_OR_RETURN(
        collective, learner::Collective::Connect("127.0.0.1", b.store_port, 0, 1, 60, backend));
  }
  std::vector<torch::Tensor> params = scorer.model().TrainableParameters();
  for (const auto& p : head->parameters()) params.push_back(p);
  torch::optim::Adam adam(params, torch::optim::AdamOptions(1e-4));
  auto step_minibatch = [&](int first, int count) -> absl::Status {
    adam.zero_grad();
    for (int m = first; m < first + count; m += b.microbatch) {
      std::vector<models::ScoringRequest> micro;
      for (int i = m; i < std::min(first + count, m + b.microbatch); ++i) {
        micro.push_back(prompts[i % prompts.size()]);
      }
      VIPER_ASSIGN_OR_RETURN(auto out, scorer.Score(micro));
      torch::Tensor loss =
          -out.log_probs.select(1, 0).sum() / count + 0.5 * out.values.pow(2).sum() / count;
      loss.backward();
    }
    std::vector<torch::Tensor> grads;
    for (const auto& p : params) {
      grads.push_back(p.grad().defined() ? p.grad().flatten() : torch::zeros_like(p).flatten());
    }
    torch::Tensor flat = torch::cat(grads);
    if (collective) collective->AllReduceSum(flat);
    torch::nn::utils::clip_grad_norm_(params, 0.5);
    adam.step();
    return absl::OkStatus();
  };
  VIPER_RETURN_IF_ERROR(step_minibatch(0, std::min(b.minibatch, b.steps)));  // warm-up
  if (device.is_cuda()) torch::cuda::synchronize();
  const auto start = std::chrono::steady_clock::now();
  for (int e = 0; e < b.epochs; ++e) {
    for (int first = 0; first < b.steps; first += b.minibatch) {
      VIPER_RETURN_IF_ERROR(step_minibatch(first, std::min(b.minibatch, b.steps - first)));
    }
  }
  if (device.is_cuda()) torch::cuda::synchronize();
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return json{{"steps", b.steps},
              {"epochs", b.epochs},
              {"minibatch", b.minibatch},
              {"microbatch", b.microbatch},
              {"backend", b.backend.empty() ? "none" : b.backend},
              {"collective_device", collective ? collective->device().str() : "none"},
              {"seconds_per_update", s},
              {"peak_rss_mib", PeakResidentMiB()}};
}

void AddScorerFlags(ArgParser& p) {
  p.AddString("shape", "bench", "bench (hidden 512, 8 layers) | llama-3.2-1b | mistral-7b");
  p.AddInt("envs", 8, "prompts per step");
  p.AddInt("prompt-tokens", 250, "mean prompt length");
  p.AddInt("candidates", 30, "candidates per prompt");
  p.AddInt("candidate-tokens", 8, "mean candidate length");
  p.AddInt(
      "prefix-groups", 6,
      "candidates fall into this many groups that share all but their last 2 tokens, as ALFWorld's "
      "\"go to cabinet 1..6\" do (0 = independent random candidates)");
  p.AddInt("repeats", 1, "timed steps per mode (after one warm-up)");
  p.AddInt("threads", 0, "torch intra-op threads (0 = default)");
  p.AddBool("skip-naive", "time only the shared scorer");
  p.AddString("device", "cpu", "cpu, cuda or cuda:N");
  p.AddString("dtype", "float32", "float32, bfloat16 or float16");
  p.AddInt("ppo-steps", 0,
           "also time one PPO update over this many steps (the quickstart's 400; 0 = skip): "
           "scoring with autograd, backward, gradient all-reduce, Adam, on synthetic samples");
  p.AddInt("ppo-epochs", 1, "epochs of that update (PPO's default is 4; the time scales with it)");
  p.AddInt("ppo-minibatch", 250, "samples per optimiser step");
  p.AddInt("ppo-microbatch", 8, "samples per forward/backward pass (gradients accumulate)");
  p.AddString("backend", "",
              "c10d backend the update's gradients go through (gloo | nccl; '' = none)");
  p.AddInt("store-port", 29555, "TCPStore port of that one-rank collective");
  p.AddBool("json", "print JSON");
}

absl::StatusOr<models::LlamaConfig> ConfigForShape(const std::string& shape) {
  if (shape == "bench") {
    models::LlamaConfig config = models::TinyLlamaConfig(32000, 512, 8, 8, 8, 1408);
    config.max_position_embeddings = 4096;
    return config;
  }
  if (shape == "llama-3.2-1b") return models::Llama32_1BShape();
  if (shape == "mistral-7b") return models::Mistral7BShape();
  return absl::InvalidArgumentError(absl::StrCat("unknown --shape '", shape, "'"));
}

absl::StatusOr<torch::ScalarType> DtypeFromFlag(const std::string& name) {
  absl::StatusOr<torch::ScalarType> dtype = models::ParseDtype(name);
  if (!dtype.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("--dtype: ", dtype.status().message()));
  }
  return dtype;
}

// Keeps ParseAvailableDevice's code: an unavailable device is not a bad argument.
absl::StatusOr<torch::Device> DeviceFromFlag(const std::string& name) {
  absl::StatusOr<torch::Device> device = models::ParseAvailableDevice(name);
  if (!device.ok()) {
    return absl::Status(device.status().code(),
                        absl::StrCat("--device: ", device.status().message()));
  }
  return device;
}

int64_t ParameterCount(const models::LlamaConfig& config) {
  int64_t params = 0;
  for (const auto& [name, s] : models::LlamaTensorShapes(config)) {
    int64_t n = 1;
    for (int64_t d : s) n *= d;
    params += n;
  }
  return params;
}

// Refuses up front a CPU run whose random weights would not fit, rather than swapping or being
// killed part-way.
absl::Status CheckFitsInMemory(const std::string& shape, int64_t params, torch::Device device) {
  const double weights_mib = params * 4.0 / (1 << 20);  // built in float32 before conversion
  if (device.is_cpu() && weights_mib * 1.2 > AvailableMemoryMiB()) {
    return absl::ResourceExhaustedError(
        absl::StrFormat("--shape %s needs ~%.0f MiB for random float32 weights, %.0f MiB "
                        "available; run it on a GPU machine",
                        shape, weights_mib, AvailableMemoryMiB()));
  }
  return absl::OkStatus();
}

// The shape of one step's scoring: envs prompts, each with its candidates.
struct Workload {
  int envs = 0;
  int candidates = 0;
  int prompt_tokens = 0;
  int cand_tokens = 0;
  int groups = 0;  // --prefix-groups
};

Workload WorkloadFromFlags(const ArgParser& p) {
  Workload w;
  w.envs = static_cast<int>(p.GetInt("envs"));
  w.candidates = static_cast<int>(p.GetInt("candidates"));
  w.prompt_tokens = static_cast<int>(p.GetInt("prompt-tokens"));
  w.cand_tokens = static_cast<int>(p.GetInt("candidate-tokens"));
  w.groups = static_cast<int>(p.GetInt("prefix-groups"));
  return w;
}

absl::Status CheckWorkload(const Workload& w, int64_t repeats) {
  if (w.envs < 1 || w.candidates < 1 || w.prompt_tokens < 2 || w.cand_tokens < 1 || repeats < 1 ||
      w.groups < 0) {
    return absl::InvalidArgumentError(
        "--envs, --candidates, --repeats >= 1; --prompt-tokens >= 2; "
        "--candidate-tokens >= 1; --prefix-groups >= 0");
  }
  return absl::OkStatus();
}

json WorkloadJson(const Workload& w) {
  return json{{"envs", w.envs},
              {"prompt_tokens", w.prompt_tokens},
              {"candidates", w.candidates},
              {"candidate_tokens", w.cand_tokens},
              {"prefix_groups", w.groups}};
}

// One env's request: random tokens, lengths jittered around the means. With groups, candidates
// share a prefix per group and differ in their last 2 tokens, as ALFWorld's do.
models::ScoringRequest RandomRequest(const Workload& w, int64_t vocab_size, Rng& rng) {
  models::ScoringRequest r;
  const int len = w.prompt_tokens + rng.UniformInt(-w.prompt_tokens / 10, w.prompt_tokens / 10);
  for (int t = 0; t < len; ++t) r.prompt.push_back(static_cast<int32_t>(rng.Uniform(vocab_size)));
  std::vector<std::vector<int32_t>> group_prefix(w.groups);
  for (auto& g : group_prefix) {
    const int m = std::max(1, w.cand_tokens - 2 + rng.UniformInt(-2, 2));
    for (int j = 0; j < m; ++j) g.push_back(static_cast<int32_t>(rng.Uniform(vocab_size)));
  }
  for (int k = 0; k < w.candidates; ++k) {
    std::vector<int32_t> c = w.groups > 0 ? group_prefix[k % w.groups] : std::vector<int32_t>{};
    const int m = w.groups > 0 ? 2 : std::max(1, w.cand_tokens + rng.UniformInt(-2, 2));
    for (int j = 0; j < m; ++j) c.push_back(static_cast<int32_t>(rng.Uniform(vocab_size)));
    r.candidates.push_back(c);
  }
  return r;
}

// The same batch for every run (fixed seed), so timings compare across machines and commits.
std::vector<models::ScoringRequest> RandomBatch(const Workload& w, int64_t vocab_size) {
  Rng rng(3);
  std::vector<models::ScoringRequest> batch;
  for (int b = 0; b < w.envs; ++b) batch.push_back(RandomRequest(w, vocab_size, rng));
  return batch;
}

// A random-weight model with LoRA (as PPO trains it), its value head, and the scorer over both.
struct ScorerUnderTest {
  std::shared_ptr<models::LlamaModelImpl> model;
  models::ValueHead value_head;
  models::ActionScorer scorer;
};

ScorerUnderTest BuildScorer(const models::LlamaConfig& config, torch::Device device,
                            torch::ScalarType dtype) {
  auto model = models::LlamaModelImpl::Random(config, 1);
  models::LoraOptions lora;  // r 32, alpha 16 on q,k,v,o
  lora.dropout = 0;
  model->EnableLora(lora);
  model->to(device, dtype);
  models::ValueHead value_head(config.hidden_size);
  value_head->to(device, dtype);
  ScorerUnderTest s{
      model, value_head,
      models::ActionScorer(model, value_head, models::ScoreNormalisation::kTokenMean)};
  s.scorer.model().eval();
  return s;
}

struct Timing {
  double seconds_per_step = 0;
  double tokens_per_s = 0;
  int64_t tokens = 0;  // per step
  double peak_rss_mib = 0;
};

// One warm-up step, then `repeats` timed ones (CUDA synchronised, so the clock sees the GPU work).
absl::StatusOr<Timing> TimeMode(const models::ActionScorer& scorer,
                                const std::vector<models::ScoringRequest>& batch,
                                models::ScoringMode mode, int64_t repeats, torch::Device device) {
  auto warm = scorer.Score(batch, mode);
  if (!warm.ok()) return warm.status();
  if (device.is_cuda()) torch::cuda::synchronize();
  const auto start = std::chrono::steady_clock::now();
  int64_t tokens = 0;
  for (int i = 0; i < repeats; ++i) {
    auto out = scorer.Score(batch, mode);
    if (!out.ok()) return out.status();
    tokens += out->tokens_processed;
  }
  if (device.is_cuda()) torch::cuda::synchronize();
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return Timing{s / repeats, tokens / s, tokens / repeats, PeakResidentMiB()};
}

json TimingJson(const Timing& t) {
  return json{{"seconds_per_step", t.seconds_per_step},
              {"tokens_per_step", t.tokens},
              {"decoder_tokens_per_s", t.tokens_per_s},
              {"peak_rss_mib", t.peak_rss_mib}};
}

double MaxAbsDiff(const torch::Tensor& a, const torch::Tensor& b) {
  return (a - b).abs().max().to(torch::kCPU).item<double>();
}

// Times the naive mode into `out`, with the speedups over it, and how far the faster modes'
// log-probs are from its.
absl::Status AddNaiveComparison(const models::ActionScorer& scorer,
                                const std::vector<models::ScoringRequest>& batch, int64_t repeats,
                                torch::Device device, const Timing& trie, const Timing& shared,
                                json& out) {
  VIPER_ASSIGN_OR_RETURN(const Timing naive,
                         TimeMode(scorer, batch, models::ScoringMode::kNaive, repeats, device));
  out["naive"] = TimingJson(naive);
  out["speedup_shared_over_naive"] = naive.seconds_per_step / shared.seconds_per_step;
  out["speedup_trie_over_naive"] = naive.seconds_per_step / trie.seconds_per_step;
  // The modes must agree (invariant 1): max |delta log p| over every candidate token.
  auto a = scorer.Score(batch, models::ScoringMode::kShared);
  auto t = scorer.Score(batch, models::ScoringMode::kTrie);
  auto b = scorer.Score(batch, models::ScoringMode::kNaive);
  if (!a.ok() || !b.ok() || !t.ok())
    return !a.ok() ? a.status() : !t.ok() ? t.status() : b.status();
  out["max_abs_token_logprob_diff"] = MaxAbsDiff(a->token_logprobs, b->token_logprobs);
  out["max_abs_token_logprob_diff_trie"] = MaxAbsDiff(t->token_logprobs, b->token_logprobs);
  return absl::OkStatus();
}

// Times one PPO update into out["ppo_update"]: LoRA unmerged and autograd on, as in training.
absl::Status AddPpoUpdate(const ArgParser& p, ScorerUnderTest& s,
                          const std::vector<models::ScoringRequest>& batch, torch::Device device,
                          json& out) {
  PpoUpdateBench b{static_cast<int>(p.GetInt("ppo-steps")),
                   static_cast<int>(p.GetInt("ppo-epochs")),
                   static_cast<int>(p.GetInt("ppo-minibatch")),
                   static_cast<int>(p.GetInt("ppo-microbatch")),
                   p.GetString("backend"),
                   static_cast<int>(p.GetInt("store-port"))};
  if (b.epochs < 1 || b.minibatch < 1 || b.microbatch < 1) {
    return absl::InvalidArgumentError(
        "--ppo-epochs, --ppo-minibatch, --ppo-microbatch must be >= 1");
  }
  torch::AutoGradMode grad(true);
  s.model->UnmergeLora();
  VIPER_ASSIGN_OR_RETURN(json ppo, TimePpoUpdate(s.scorer, s.value_head, batch, b, device));
  out["ppo_update"] = ppo;
  return absl::OkStatus();
}

}  // namespace

int BenchScorer(const Args& args) {
  ArgParser p("bench scorer",
              "Action scoring on an ALFWorld-shaped workload (envs x prompt tokens x candidates x "
              "candidate tokens): "
              "time per step with the shared-prefix scorer vs scoring every prompt+candidate on "
              "its own, their ratio, "
              "tokens/s and peak RSS. Random weights; --shape builds published model shapes (for "
              "GPU machines).");
  AddScorerFlags(p);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  const std::string shape = p.GetString("shape");
  absl::StatusOr<models::LlamaConfig> config = ConfigForShape(shape);
  if (!config.ok()) return Fail(config.status());
  absl::StatusOr<torch::ScalarType> dtype = DtypeFromFlag(p.GetString("dtype"));
  if (!dtype.ok()) return Fail(dtype.status());
  absl::StatusOr<torch::Device> device = DeviceFromFlag(p.GetString("device"));
  if (!device.ok()) return Fail(device.status());
  const int64_t params = ParameterCount(*config);
  if (absl::Status fits = CheckFitsInMemory(shape, params, *device); !fits.ok()) return Fail(fits);
  if (p.GetInt("threads") > 0) torch::set_num_threads(static_cast<int>(p.GetInt("threads")));
  const Workload workload = WorkloadFromFlags(p);
  const int64_t repeats = p.GetInt("repeats");
  if (absl::Status valid = CheckWorkload(workload, repeats); !valid.ok()) return Fail(valid);

  ScorerUnderTest s = BuildScorer(*config, *device, *dtype);
  const std::vector<models::ScoringRequest> batch = RandomBatch(workload, config->vocab_size);
  torch::NoGradGuard no_grad;
  s.model->MergeLora();  // acting path
  auto trie = TimeMode(s.scorer, batch, models::ScoringMode::kTrie, repeats, *device);
  if (!trie.ok()) return Fail(trie.status());
  auto shared = TimeMode(s.scorer, batch, models::ScoringMode::kShared, repeats, *device);
  if (!shared.ok()) return Fail(shared.status());
  json out = {{"shape", shape},
              {"device", p.GetString("device")},
              {"dtype", p.GetString("dtype")},
              {"threads", torch::get_num_threads()},
              {"params", params},
              {"workload", WorkloadJson(workload)},
              {"trie", TimingJson(*trie)},
              {"speedup_trie_over_shared", shared->seconds_per_step / trie->seconds_per_step},
              {"shared", TimingJson(*shared)}};
  if (!p.GetBool("skip-naive")) {
    absl::Status naive = AddNaiveComparison(s.scorer, batch, repeats, *device, *trie, *shared, out);
    if (!naive.ok()) return Fail(naive);
  }
  if (p.GetInt("ppo-steps") > 0) {
    if (absl::Status ppo = AddPpoUpdate(p, s, batch, *device, out); !ppo.ok()) return Fail(ppo);
  }
  std::cout << out.dump(1) << "\n";  // JSON with or without --json
  return 0;
}

}  // namespace viper::bench
