#include <malloc.h>
#include <signal.h>

#include <algorithm>
#include <chrono>
#include <fstream>
#include <iostream>
#include <thread>

#include <torch/torch.h>

#include "absl/strings/str_format.h"
#include "absl/strings/strip.h"
#include "captioner_service/caption_client.h"
#include "captioner_service/training/caption_dataset.h"
#include "captioner_service/caption_server.h"
#include "captioner_service/florence/florence_captioner.h"
#include "bench/bench_commands.h"
#include "models/core/device.h"
#include "nlohmann/json.hpp"

namespace viper::bench {

using nlohmann::json;

namespace {

double Percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<size_t>(q * (v.size() - 1) + 0.5))];
}

}  // namespace

int BenchCaptioner(const Args& args) {
  ArgParser p("bench captioner", "Captions/s in-process at batch 1 and 16, through the service with 16 concurrent "
                                 "clients (distinct frames, cache off), and cache-hit latency.");
  p.AddString("model", "runs/captioner", "captioner model folder");
  p.AddInt("frames", 96, "distinct valid_unseen frames to caption");
  p.AddInt("clients", 16, "concurrent service clients");
  p.AddInt("threads", 1, "torch threads (1 leaves the other core to gRPC; both modes use the same)");
  p.AddInt("trials", 3, "runs of each mode, interleaved; the medians are reported");
  p.AddBool("json", "print JSON");
  AddCaptionServerFlags(p);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  torch::set_num_threads(static_cast<int>(std::max<int64_t>(1, p.GetInt("threads"))));
  auto loaded = captioner_service::FlorenceCaptioner::Load(p.GetString("model"));
  if (!loaded.ok()) return Fail(loaded.status());
  std::shared_ptr<captioner_service::FlorenceCaptioner> cap(std::move(*loaded));
  captioner_service::FrameCollectionOptions fo;
  fo.split = env::Split::kValidUnseen;
  fo.max_games = 134;
  fo.max_frames = static_cast<size_t>(std::max<int64_t>(16, p.GetInt("frames")));
  auto frames = captioner_service::CollectFrames(fo);
  if (!frames.ok()) return Fail(frames.status());
  const size_t n = frames->size();
  captioner_service::CaptionSettings settings;
  auto in_process = [&](size_t batch) -> absl::StatusOr<double> {
    const auto start = std::chrono::steady_clock::now();
    for (size_t i = 0; i < n; i += batch) {
      std::vector<const captioner_service::Image*> imgs;
      for (size_t j = i; j < std::min(n, i + batch); ++j) imgs.push_back(&(*frames)[j].image);
      auto r = cap->Caption(imgs, settings);
      if (!r.ok()) return r.status();
    }
    return n / std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  };
  auto options = CaptionServerOptionsFromFlags(p);
  if (!options.ok()) return Fail(options.status());
  options->cache_capacity = 0;  // every request reaches the model
  auto server = captioner_service::StartCaptionServer(*options, cap);
  if (!server.ok()) return Fail(server.status());
  const std::string target = absl::StrCat("127.0.0.1:", (*server)->port());
  const int clients = static_cast<int>(std::max<int64_t>(1, p.GetInt("clients")));
  std::atomic<int> errors{0};
  auto through_service = [&]() -> double {
    std::atomic<size_t> next{0};
    const auto start = std::chrono::steady_clock::now();
    std::vector<std::thread> threads;
    for (int c = 0; c < clients; ++c) {
      threads.emplace_back([&] {
        captioner_service::CaptionClient client(captioner_service::CreateCaptionChannel(target));
        for (size_t i = next++; i < n; i = next++) {
          auto r = client.Caption({(*frames)[i].image}, settings);
          if (!r.ok()) ++errors;
        }
      });
    }
    for (auto& t : threads) t.join();
    return n / std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  };
  // Interleaved trials, so a neighbour's burst of load on the shared cores hits every mode alike.
  std::vector<double> b1s, b16s, services;
  for (int64_t t = 0; t < std::max<int64_t>(1, p.GetInt("trials")); ++t) {
    auto b1 = in_process(1);
    if (!b1.ok()) return Fail(b1.status());
    auto b16 = in_process(16);
    if (!b16.ok()) return Fail(b16.status());
    b1s.push_back(*b1);
    b16s.push_back(*b16);
    services.push_back(through_service());
  }
  (*server)->Shutdown();
  auto median = [](std::vector<double> v) {
    std::sort(v.begin(), v.end());
    return v[v.size() / 2];
  };
  const double b1 = median(b1s), b16 = median(b16s), service_rate = median(services);

  // Cache hits: the same frame again and again against a caching server.
  options->cache_capacity = 1024;
  auto cached_server = captioner_service::StartCaptionServer(*options, cap);
  if (!cached_server.ok()) return Fail(cached_server.status());
  captioner_service::CaptionClient client(captioner_service::CreateCaptionChannel(absl::StrCat("127.0.0.1:", (*cached_server)->port())));
  std::vector<double> hit_ms;
  int hits = 0;
  for (int i = 0; i < 201; ++i) {
    const auto t = std::chrono::steady_clock::now();
    auto r = client.Caption({(*frames)[0].image}, settings);
    const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t).count();
    if (!r.ok()) return Fail(r.status());
    if (i > 0) {
      hit_ms.push_back(ms);
      hits += (*r)[0].cached;
    }
  }
  json out = {{"model", p.GetString("model")}, {"model_id", cap->model_id()}, {"frames", n},
              {"in_process_batch1_captions_per_s", b1}, {"in_process_batch16_captions_per_s", b16},
              {"service_captions_per_s", service_rate}, {"service_clients", clients},
              {"service_errors", errors.load()},
              {"service_over_in_process_batch16", service_rate / b16}, {"trials", b1s.size()},
              {"threads", torch::get_num_threads()},
              {"cache_hit_rate", hits / 200.0}, {"cache_hit_latency_ms_p50", Percentile(hit_ms, 0.5)},
              {"cache_hit_latency_ms_p99", Percentile(hit_ms, 0.99)}};
  std::cout << out.dump(1) << "\n";
  return 0;
}

}  // namespace viper::bench
