// `viper bench captioner-load`: many concurrent actors against a CaptionerService for a while.
// By default the server runs in this process around a FakeCaptioner with a fixed per-batch
// latency and a small queue, so the run exercises batching, the queue bound and deadlines; with
// --target it loads an external server instead. Prints JSON: calls by status, latency
// percentiles, throughput, batch sizes and resident memory sampled every second. Exits 1 if any
// call got something other than a correct caption, RESOURCE_EXHAUSTED or DEADLINE_EXCEEDED.
#include <algorithm>
#include <atomic>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <map>
#include <memory>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "absl/synchronization/mutex.h"
#include "absl/synchronization/notification.h"
#include "absl/time/clock.h"
#include "captioner_service/caption_client.h"
#include "captioner_service/caption_server.h"
#include "captioner_service/fake_captioner.h"
#include "bench/bench_commands.h"
#include "common/proc_stats.h"
#include "common/random.h"
#include "nlohmann/json.hpp"

namespace viper::bench {

using cli::AddCaptionServerFlags;
using cli::AddEnvFlags;
using cli::AddThreadsFlag;
using cli::ApplyThreadsFlag;
using cli::CaptionServerOptionsFromFlags;
using cli::EnvOptionsFromFlags;
using cli::Fail;
using cli::ParseOrExit;
namespace {

using nlohmann::json;

// A frame that depends only on `id`: a gradient, so every id has its own pixels.
captioner_service::Image FrameFor(uint64_t id, int size) {
  captioner_service::Image image{size, size, std::string(static_cast<size_t>(size) * size * 3, '\0')};
  const uint64_t mix = MixSeed(id);
  char* p = image.rgb.data();
  for (int y = 0; y < size; ++y) {
    for (int x = 0; x < size; ++x) {
      *p++ = static_cast<char>((mix & 0xff) + x);
      *p++ = static_cast<char>(((mix >> 8) & 0xff) + y);
      *p++ = static_cast<char>(((mix >> 16) & 0xff) + x + y);
    }
  }
  return image;
}

double Percentile(std::vector<double>& values, double q) {
  if (values.empty()) return 0;
  const size_t k = std::min(values.size() - 1, static_cast<size_t>(q * (values.size() - 1) + 0.5));
  std::nth_element(values.begin(), values.begin() + static_cast<std::ptrdiff_t>(k), values.end());
  return values[k];
}

// One sample's value from exposition text ("name value"); 0 when absent.
double Sample(const std::string& text, absl::string_view series) {
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    if (absl::ConsumePrefix(&line, series) && absl::ConsumePrefix(&line, " ")) {
      double v = 0;
      if (absl::SimpleAtod(line, &v)) return v;
    }
  }
  return 0;
}

struct ClientTally {
  std::map<std::string, int64_t> by_status;
  std::vector<double> ok_latency_ms;
  int64_t images_ok = 0;
  int64_t cached = 0;
  int64_t wrong_captions = 0;
  std::string first_unexpected;
};

absl::StatusOr<std::string> ReadToken(const std::string& path) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open --auth-token-file ", path));
  std::stringstream ss;
  ss << in.rdbuf();
  return std::string(absl::StripAsciiWhitespace(ss.str()));
}

}  // namespace

int CaptionLoadTest(const Args& args) {
  ArgParser p("bench captioner-load",
              "Concurrent clients call a CaptionerService for --seconds; prints JSON with calls by "
              "status, latency p50/p99, throughput, batch sizes and VmRSS (start, end, max). "
              "Without --target the server runs in-process around a fake captioner.");
  p.AddInt("seconds", 60, "how long the clients run");
  p.AddInt("clients", 64, "concurrent clients (threads, each with its own CaptionClient)");
  p.AddInt("images-per-request", 4, "frames per Caption call (an actor's envs)");
  p.AddInt("image-size", 64, "frame width and height");
  p.AddInt("distinct-images", 100000, "frames are drawn from this many distinct ones (cache hits)");
  p.AddInt("deadline-ms", 1000, "client deadline per call");
  p.AddInt("busy-backoff-ms", 20, "after RESOURCE_EXHAUSTED a client waits 1/2..1 of this");
  p.AddInt("seed", 1, "seed for the clients' frame choices");
  p.AddString("target", "", "host:port of a running server; empty: start one in-process");
  p.AddString("auth-token-file", "", "with --target: file holding the bearer token");
  p.AddInt("server-pid", 0, "with --target: sample this process's VmRSS (the server) instead of the client's");
  p.AddInt("max-batch", 16, "in-process server: images per batch");
  p.AddInt("max-wait-us", 3000, "in-process server: wait after the first queued image");
  p.AddInt("max-queue", 64, "in-process server: queued images before RESOURCE_EXHAUSTED");
  p.AddInt("cache", 1024, "in-process server: cache capacity (0: off)");
  p.AddInt("batch-latency-ms", 20, "in-process fake captioner: time per batch");
  p.AddInt("image-latency-us", 1000, "in-process fake captioner: extra time per image");
  p.AddString("output", "", "also write the JSON report to this file");
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;

  struct IntFlag {
    const char* name;
    int64_t lo, hi;
  };
  for (const IntFlag& f : std::vector<IntFlag>{{"seconds", 1, 86400},
                                               {"clients", 1, 4096},
                                               {"images-per-request", 1, 4096},
                                               {"image-size", 1, 2048},
                                               {"distinct-images", 1, int64_t{1} << 40},
                                               {"deadline-ms", 1, 3600000},
                                               {"busy-backoff-ms", 0, 60000},
                                               {"max-batch", 1, 4096},
                                               {"max-wait-us", 0, 10000000},
                                               {"max-queue", 1, 1 << 24},
                                               {"cache", 0, 1 << 26},
                                               {"batch-latency-ms", 0, 60000},
                                               {"image-latency-us", 0, 60000000}}) {
    const int64_t v = p.GetInt(f.name);
    if (v < f.lo || v > f.hi) {
      return Fail(absl::InvalidArgumentError(
          absl::StrCat("--", f.name, " must be in ", f.lo, "..", f.hi, ", got ", v)));
    }
  }
  const int clients = static_cast<int>(p.GetInt("clients"));
  const int per_request = static_cast<int>(p.GetInt("images-per-request"));
  const int image_size = static_cast<int>(p.GetInt("image-size"));
  const uint64_t distinct = static_cast<uint64_t>(p.GetInt("distinct-images"));
  const absl::Duration run_for = absl::Seconds(p.GetInt("seconds"));
  const int64_t busy_backoff_ms = p.GetInt("busy-backoff-ms");
  const std::string& target_flag = p.GetString("target");
  const bool in_process = target_flag.empty();

  std::shared_ptr<captioner_service::FakeCaptioner> fake;
  std::unique_ptr<captioner_service::CaptionServer> server;
  std::string target = target_flag;
  std::string token;
  captioner_service::CaptionServerOptions server_options;
  if (in_process) {
    captioner_service::FakeCaptionerOptions fake_options;
    fake_options.latency_per_batch = absl::Milliseconds(p.GetInt("batch-latency-ms"));
    fake_options.latency_per_image = absl::Microseconds(p.GetInt("image-latency-us"));
    fake_options.record_calls = false;
    fake = std::make_shared<captioner_service::FakeCaptioner>(fake_options);
    server_options.max_batch = static_cast<int>(p.GetInt("max-batch"));
    server_options.max_wait = absl::Microseconds(p.GetInt("max-wait-us"));
    server_options.max_queued_images = static_cast<int>(p.GetInt("max-queue"));
    server_options.max_images_per_request =
        std::min(server_options.max_images_per_request, server_options.max_queued_images);
    server_options.cache_capacity = static_cast<size_t>(p.GetInt("cache"));
    server_options.max_threads = std::max(256, clients * 2 + 16);
    absl::StatusOr<std::unique_ptr<captioner_service::CaptionServer>> started =
        captioner_service::StartCaptionServer(server_options, fake);
    if (!started.ok()) return Fail(started.status());
    server = *std::move(started);
    target = absl::StrCat("127.0.0.1:", server->port());
  } else if (!p.GetString("auth-token-file").empty()) {
    absl::StatusOr<std::string> t = ReadToken(p.GetString("auth-token-file"));
    if (!t.ok()) return Fail(t.status());
    token = *std::move(t);
  }

  // Memory is sampled from before the first call to after the last: of this process (the server
  // runs in it without --target), or of --server-pid.
  const int64_t server_pid = p.GetInt("server-pid");
  const std::string status_file = server_pid > 0 ? absl::StrCat("/proc/", server_pid, "/status") : "/proc/self/status";
  if (!target_flag.empty() && server_pid <= 0) {
    std::cerr << "bench captioner-load: with --target and no --server-pid, rss_mib is this client process's\n";
  }
  std::vector<double> rss_samples;
  absl::Notification stop_sampling;
  std::thread sampler([&] {
    do {
      rss_samples.push_back(ProcKbFieldMiB(status_file, "VmRSS:"));
    } while (!stop_sampling.WaitForNotificationWithTimeout(absl::Seconds(1)));
    rss_samples.push_back(ProcKbFieldMiB(status_file, "VmRSS:"));
  });

  std::vector<ClientTally> tallies(clients);
  const absl::Time start = absl::Now();
  const absl::Time end = start + run_for;
  {
    std::vector<std::thread> threads;
    threads.reserve(clients);
    for (int c = 0; c < clients; ++c) {
      threads.emplace_back([&, c] {
        captioner_service::CaptionClientOptions o;
        o.deadline = absl::Milliseconds(p.GetInt("deadline-ms"));
        o.auth_token = token;
        o.max_retries = 0;  // count what the server answers, not what retries hide
        // Each client has its own channel, like separate actor processes.
        captioner_service::CaptionClient client(captioner_service::CreateCaptionChannel(target), o);
        Rng rng(MixSeed(static_cast<uint64_t>(p.GetInt("seed")), static_cast<uint64_t>(c)));
        ClientTally& tally = tallies[c];
        const captioner_service::CaptionSettings settings;
        std::vector<captioner_service::Image> images(per_request);
        while (absl::Now() < end) {
          for (captioner_service::Image& image : images)
            image = FrameFor(rng.Uniform(distinct), image_size);
          const absl::Time t0 = absl::Now();
          absl::StatusOr<std::vector<captioner_service::CaptionResult>> out =
              client.Caption(images, settings);
          const double ms = absl::ToDoubleMilliseconds(absl::Now() - t0);
          const absl::StatusCode code = out.ok() ? absl::StatusCode::kOk : out.status().code();
          ++tally.by_status[absl::StatusCodeToString(code)];
          if (out.ok()) {
            tally.ok_latency_ms.push_back(ms);
            tally.images_ok += per_request;
            for (int i = 0; i < per_request; ++i) {
              tally.cached += (*out)[i].cached;
              // The fake's caption is a function of the pixels, so every answer is checkable.
              if (in_process && (*out)[i].text != captioner_service::FakeCaptioner::CaptionFor(images[i])) {
                ++tally.wrong_captions;
              }
            }
          } else if (code == absl::StatusCode::kResourceExhausted) {
            if (busy_backoff_ms > 0) {
              absl::SleepFor(absl::Milliseconds(rng.UniformReal(0.5, 1.0) *
                                                static_cast<double>(busy_backoff_ms)));
            }
          } else if (code != absl::StatusCode::kDeadlineExceeded &&
                     tally.first_unexpected.empty()) {
            tally.first_unexpected = out.status().ToString();
          }
        }
      });
    }
    for (std::thread& t : threads) t.join();
  }
  const absl::Duration elapsed = absl::Now() - start;
  stop_sampling.Notify();
  sampler.join();

  ClientTally total;
  for (ClientTally& t : tallies) {
    for (const auto& [name, n] : t.by_status) total.by_status[name] += n;
    total.ok_latency_ms.insert(total.ok_latency_ms.end(), t.ok_latency_ms.begin(),
                               t.ok_latency_ms.end());
    total.images_ok += t.images_ok;
    total.cached += t.cached;
    total.wrong_captions += t.wrong_captions;
    if (total.first_unexpected.empty()) total.first_unexpected = t.first_unexpected;
  }
  int64_t calls = 0;
  int64_t unexpected = 0;
  for (const auto& [name, n] : total.by_status) {
    calls += n;
    if (name != "OK" && name != "RESOURCE_EXHAUSTED" && name != "DEADLINE_EXCEEDED") {
      unexpected += n;
    }
  }
  const double seconds = absl::ToDoubleSeconds(elapsed);
  json report;
  report["target"] = in_process ? "in-process" : target;
  report["seconds"] = seconds;
  report["clients"] = clients;
  report["images_per_request"] = per_request;
  report["image_size"] = image_size;
  report["calls"] = calls;
  report["calls_by_status"] = total.by_status;
  report["unexpected_calls"] = unexpected;
  if (!total.first_unexpected.empty()) report["first_unexpected"] = total.first_unexpected;
  report["wrong_captions"] = total.wrong_captions;
  report["ok_calls_per_s"] = static_cast<double>(total.ok_latency_ms.size()) / seconds;
  report["ok_images_per_s"] = static_cast<double>(total.images_ok) / seconds;
  report["cached_images"] = total.cached;
  report["ok_latency_ms"] = {{"p50", Percentile(total.ok_latency_ms, 0.50)},
                             {"p90", Percentile(total.ok_latency_ms, 0.90)},
                             {"p99", Percentile(total.ok_latency_ms, 0.99)},
                             {"max", Percentile(total.ok_latency_ms, 1.0)}};
  const double rss_max = *std::max_element(rss_samples.begin(), rss_samples.end());
  report["rss_process"] = server_pid > 0 ? absl::StrCat("server pid ", server_pid) : std::string("this process");
  report["rss_mib"] = {{"start", rss_samples.front()},
                       {"end", rss_samples.back()},
                       {"max", rss_max},
                       {"samples", rss_samples}};
  if (in_process) {
    const std::string metrics = server->metrics_registry().Expose();
    const double batches = Sample(metrics, "viper_captioner_batches_total");
    report["server"] = {
        {"max_batch", server_options.max_batch},
        {"max_wait_us", absl::ToInt64Microseconds(server_options.max_wait)},
        {"max_queued_images", server_options.max_queued_images},
        {"batches", batches},
        {"mean_batch_size",
         batches > 0 ? Sample(metrics, "viper_captioner_batch_size_sum") / batches : 0.0},
        {"largest_batch", fake->largest_batch()},
        {"images_captioned", fake->images_captioned()},
        {"cache_hits", Sample(metrics, "viper_captioner_cache_hits_total")},
        {"cache_misses", Sample(metrics, "viper_captioner_cache_misses_total")},
        {"dropped_images", Sample(metrics, "viper_captioner_dropped_images_total")},
        {"mean_queue_wait_ms",
         1000 * Sample(metrics, "viper_captioner_queue_wait_seconds_sum") /
             std::max(1.0, Sample(metrics, "viper_captioner_queue_wait_seconds_count"))}};
    server->Shutdown();
  }
  const std::string text = report.dump(2);
  std::cout << text << std::endl;
  if (!p.GetString("output").empty()) {
    std::ofstream out(p.GetString("output"));
    out << text << "\n";
    if (!out) {
      return Fail(absl::UnavailableError(absl::StrCat("cannot write ", p.GetString("output"))));
    }
  }
  if (unexpected > 0 || total.wrong_captions > 0) {
    std::fprintf(stderr, "viper: %lld unexpected calls, %lld wrong captions\n",
                 static_cast<long long>(unexpected), static_cast<long long>(total.wrong_captions));
    return 1;
  }
  return 0;
}

}  // namespace viper::bench
