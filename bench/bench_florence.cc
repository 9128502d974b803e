// viper bench florence: captioning throughput of a random-weight Florence-2 of a published shape
// (base: 0.23 B parameters, 768 x 768 input) at several batch sizes, on the CPU or a GPU. Needs no
// model folder, tokenizer or environment, so it runs on a bare GPU machine.
#include <chrono>
#include <iostream>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "bench/bench_commands.h"
#include "common/proc_stats.h"
#include "models/core/device.h"
#include "models/florence2/florence2.h"
#include "models/generation/generation.h"
#include "nlohmann/json.hpp"

namespace viper::bench {
namespace {

using nlohmann::json;

absl::StatusOr<std::vector<int64_t>> ParseBatches(const std::string& text) {
  std::vector<int64_t> out;
  for (absl::string_view part : absl::StrSplit(text, ',')) {
    int64_t b = 0;
    if (!absl::SimpleAtoi(part, &b) || b < 1 || b > 4096) {
      return absl::InvalidArgumentError(
          absl::StrCat("--batches: '", part, "' is not a batch size in 1..4096"));
    }
    out.push_back(b);
  }
  return out;
}

struct CaptionTiming {
  double seconds = 0;
  double mean_tokens = 0;
};

// One timed captioning call of `batch` images: image + prompt encoding, then generation.
absl::StatusOr<CaptionTiming> CaptionBatch(models::Florence2ModelImpl& model, int64_t batch,
                                           const models::GenerationOptions& g, torch::Device device,
                                           torch::ScalarType dtype) {
  const models::Florence2Config& c = model.config();
  torch::NoGradGuard no_grad;
  const torch::Tensor pixels =
      torch::randn({batch, 3, c.image_height, c.image_width}, torch::dtype(dtype).device(device));
  // "<s>" + a few prompt tokens + "</s>", as the processor gives a task prompt.
  const torch::Tensor prompt =
      torch::tensor({0, 10, 20, 30, 40, 2}, torch::dtype(torch::kInt64).device(device))
          .unsqueeze(0)
          .expand({batch, -1})
          .contiguous();
  if (device.is_cuda()) torch::cuda::synchronize();
  const auto start = std::chrono::steady_clock::now();
  auto encoded = model.Encode(pixels, prompt);
  auto stepper = model.MakeStepper(encoded, g.num_beams);
  auto generated = models::Generate(*stepper, batch, g);
  if (!generated.ok()) return generated.status();
  if (device.is_cuda()) torch::cuda::synchronize();
  CaptionTiming t;
  t.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  for (const auto& ids : *generated) t.mean_tokens += static_cast<double>(ids.size()) / batch;
  return t;
}

}  // namespace

int BenchFlorence(const Args& args) {
  ArgParser p("bench florence",
              "Captions/s of a random-weight Florence-2 of a published shape at several batch "
              "sizes (random images; generation as the captioner runs it).");
  p.AddString("shape", "base", "base (microsoft/Florence-2-base, 768 px) | tiny (test-sized)");
  p.AddString("batches", "1,16,64", "batch sizes, comma-separated");
  p.AddInt("max-new-tokens", 32, "decoding length cap (random weights rarely stop earlier)");
  p.AddInt("beams", 1, "beam width (the paper's captioning uses 3)");
  p.AddInt("repeats", 1, "timed calls per batch size (after one warm-up)");
  p.AddString("device", "cpu", "cpu, cuda or cuda:N");
  p.AddString("dtype", "float32", "float32, bfloat16 or float16");
  p.AddInt("threads", 0, "torch intra-op threads (0 = default)");
  p.AddBool("json", "print JSON");
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  const std::string shape = p.GetString("shape");
  if (shape != "base" && shape != "tiny") {
    return Fail(
        absl::InvalidArgumentError(absl::StrCat("--shape '", shape, "' is not base or tiny")));
  }
  auto batches = ParseBatches(p.GetString("batches"));
  if (!batches.ok()) return Fail(batches.status());
  auto device = models::ParseAvailableDevice(p.GetString("device"));
  if (!device.ok()) return Fail(device.status());
  auto dtype = models::ParseDtype(p.GetString("dtype"));
  if (!dtype.ok()) return Fail(dtype.status());
  if (p.GetInt("max-new-tokens") < 1 || p.GetInt("beams") < 1 || p.GetInt("repeats") < 1) {
    return Fail(absl::InvalidArgumentError("--max-new-tokens, --beams and --repeats must be >= 1"));
  }
  if (p.GetInt("threads") > 0) torch::set_num_threads(static_cast<int>(p.GetInt("threads")));

  const models::Florence2Config config =
      shape == "base" ? models::Florence2BaseConfig() : models::TinyFlorence2Config();
  auto model = models::Florence2ModelImpl::Random(config, 7);
  model->to(*device, *dtype);
  model->eval();
  models::GenerationOptions g;
  g.max_new_tokens = static_cast<int>(p.GetInt("max-new-tokens"));
  g.num_beams = static_cast<int>(p.GetInt("beams"));
  g.repetition_penalty = 1.08;
  g.no_repeat_ngram_size = 3;
  g.decoder_start_token_id = config.text.decoder_start_token_id;
  g.eos_token_id = config.text.eos_token_id;
  g.pad_token_id = config.text.pad_token_id;
  g.forced_bos_token_id = config.text.forced_bos_token_id.value_or(-1);
  g.forced_eos_token_id = config.text.forced_eos_token_id.value_or(-1);

  json rows = json::array();
  for (int64_t batch : *batches) {
    auto warm = CaptionBatch(*model, batch, g, *device, *dtype);
    if (!warm.ok()) return Fail(warm.status());
    double seconds = 0, tokens = 0;
    for (int r = 0; r < p.GetInt("repeats"); ++r) {
      auto t = CaptionBatch(*model, batch, g, *device, *dtype);
      if (!t.ok()) return Fail(t.status());
      seconds += t->seconds;
      tokens += t->mean_tokens;
    }
    const double repeats = static_cast<double>(p.GetInt("repeats"));
    rows.push_back({{"batch", batch},
                    {"captions_per_s", batch * repeats / seconds},
                    {"seconds_per_call", seconds / repeats},
                    {"mean_generated_tokens", tokens / repeats}});
  }
  const json out = {{"shape", shape},
                    {"device", device->str()},
                    {"dtype", models::DtypeName(*dtype)},
                    {"image_size", config.image_height},
                    {"beams", g.num_beams},
                    {"max_new_tokens", g.max_new_tokens},
                    {"threads", torch::get_num_threads()},
                    {"peak_rss_mib", PeakResidentMiB()},
                    {"batches", rows}};
  std::cout << out.dump(1) << "\n";
  return 0;
}

}  // namespace viper::bench
