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

// The flags the clients and the report read, taken from the parser once.
struct LoadConfig {
  int clients = 0;
  int per_request = 0;
  int image_size = 0;
  uint64_t distinct = 0;
  absl::Duration run_for;
  absl::Duration deadline;
  int64_t busy_backoff_ms = 0;
  uint64_t seed = 0;
  int64_t server_pid = 0;
  bool in_process = false;  // no --target
  std::string target;       // host:port; the in-process server's once it has started
  std::string token;        // with --target and --auth-token-file
};

// Without --target: the fake captioner, the server around it, and the options it runs with.
struct InProcessServer {
  std::shared_ptr<captioner_service::FakeCaptioner> fake;
  std::unique_ptr<captioner_service::CaptionServer> server;
  captioner_service::CaptionServerOptions options;
};

void AddLoadTestFlags(ArgParser& p) {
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
  p.AddInt("server-pid", 0,
           "with --target: sample this process's VmRSS (the server) instead of the client's");
  p.AddInt("max-batch", 16, "in-process server: images per batch");
  p.AddInt("max-wait-us", 3000, "in-process server: wait after the first queued image");
  p.AddInt("max-queue", 64, "in-process server: queued images before RESOURCE_EXHAUSTED");
  p.AddInt("cache", 1024, "in-process server: cache capacity (0: off)");
  p.AddInt("batch-latency-ms", 20, "in-process fake captioner: time per batch");
  p.AddInt("image-latency-us", 1000, "in-process fake captioner: extra time per image");
  p.AddString("output", "", "also write the JSON report to this file");
}

// The first integer flag outside its range, in this order, as an InvalidArgument error.
absl::Status CheckFlagRanges(const ArgParser& p) {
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
      return absl::InvalidArgumentError(
          absl::StrCat("--", f.name, " must be in ", f.lo, "..", f.hi, ", got ", v));
    }
  }
  return absl::OkStatus();
}

LoadConfig LoadConfigFromFlags(const ArgParser& p) {
  LoadConfig config;
  config.clients = static_cast<int>(p.GetInt("clients"));
  config.per_request = static_cast<int>(p.GetInt("images-per-request"));
  config.image_size = static_cast<int>(p.GetInt("image-size"));
  config.distinct = static_cast<uint64_t>(p.GetInt("distinct-images"));
  config.run_for = absl::Seconds(p.GetInt("seconds"));
  config.deadline = absl::Milliseconds(p.GetInt("deadline-ms"));
  config.busy_backoff_ms = p.GetInt("busy-backoff-ms");
  config.seed = static_cast<uint64_t>(p.GetInt("seed"));
  config.server_pid = p.GetInt("server-pid");
  config.target = p.GetString("target");
  config.in_process = config.target.empty();
  return config;
}

// Starts the fake captioner and the server around it, and points config.target at the server.
absl::Status StartInProcessServer(const ArgParser& p, LoadConfig& config, InProcessServer& local) {
  captioner_service::FakeCaptionerOptions fake_options;
  fake_options.latency_per_batch = absl::Milliseconds(p.GetInt("batch-latency-ms"));
  fake_options.latency_per_image = absl::Microseconds(p.GetInt("image-latency-us"));
  fake_options.record_calls = false;
  local.fake = std::make_shared<captioner_service::FakeCaptioner>(fake_options);
  captioner_service::CaptionServerOptions& options = local.options;
  options.max_batch = static_cast<int>(p.GetInt("max-batch"));
  options.max_wait = absl::Microseconds(p.GetInt("max-wait-us"));
  options.max_queued_images = static_cast<int>(p.GetInt("max-queue"));
  options.max_images_per_request =
      std::min(options.max_images_per_request, options.max_queued_images);
  options.cache_capacity = static_cast<size_t>(p.GetInt("cache"));
  // A gRPC thread for every client's call, so RESOURCE_EXHAUSTED comes from the queue bound, not
  // from gRPC running out of threads.
  options.max_threads = std::max(256, config.clients * 2 + 16);
  absl::StatusOr<std::unique_ptr<captioner_service::CaptionServer>> started =
      captioner_service::StartCaptionServer(options, local.fake);
  if (!started.ok()) return started.status();
  local.server = *std::move(started);
  config.target = absl::StrCat("127.0.0.1:", local.server->port());
  return absl::OkStatus();
}

// Memory is sampled from before the first call to after the last: of this process (the server
// runs in it without --target), or of --server-pid.
std::string RssStatusFile(const LoadConfig& config) {
  const std::string status_file = config.server_pid > 0
                                      ? absl::StrCat("/proc/", config.server_pid, "/status")
                                      : "/proc/self/status";
  if (!config.in_process && config.server_pid <= 0) {
    std::cerr << "bench captioner-load: with --target and no --server-pid, rss_mib is this client "
                 "process's\n";
  }
  return status_file;
}

// Samples VmRSS from a /proc status file once a second on its own thread, from construction
// until Stop(), which must be called before it goes away.
class RssSampler {
 public:
  explicit RssSampler(std::string status_file)
      : status_file_(std::move(status_file)), thread_([this] { Run(); }) {}

  // Takes a last sample and returns them all, the first taken at construction.
  std::vector<double> Stop() {
    stop_.Notify();
    thread_.join();
    return std::move(samples_);
  }

 private:
  void Run() {
    do {
      samples_.push_back(ProcKbFieldMiB(status_file_, "VmRSS:"));
    } while (!stop_.WaitForNotificationWithTimeout(absl::Seconds(1)));
    samples_.push_back(ProcKbFieldMiB(status_file_, "VmRSS:"));
  }

  const std::string status_file_;
  std::vector<double> samples_;
  absl::Notification stop_;
  std::thread thread_;  // last: it starts once the members it uses exist
};

// Counts one call's answer in `tally`; returns its status code.
absl::StatusCode RecordCall(
    const LoadConfig& config, const std::vector<captioner_service::Image>& images,
    const absl::StatusOr<std::vector<captioner_service::CaptionResult>>& out, double ms,
    ClientTally& tally) {
  const absl::StatusCode code = out.ok() ? absl::StatusCode::kOk : out.status().code();
  ++tally.by_status[absl::StatusCodeToString(code)];
  if (out.ok()) {
    tally.ok_latency_ms.push_back(ms);
    tally.images_ok += config.per_request;
    for (int i = 0; i < config.per_request; ++i) {
      tally.cached += (*out)[i].cached;
      // The fake's caption is a function of the pixels, so every answer is checkable.
      if (config.in_process &&
          (*out)[i].text != captioner_service::FakeCaptioner::CaptionFor(images[i])) {
        ++tally.wrong_captions;
      }
    }
  } else if (code != absl::StatusCode::kResourceExhausted &&
             code != absl::StatusCode::kDeadlineExceeded && tally.first_unexpected.empty()) {
    // A busy server and a missed deadline are the expected ways to fail under load.
    tally.first_unexpected = out.status().ToString();
  }
  return code;
}

// Client `index`: Caption calls of random frames until `end`, each timed and counted.
void RunClient(const LoadConfig& config, int index, absl::Time end, ClientTally& tally) {
  captioner_service::CaptionClientOptions o;
  o.deadline = config.deadline;
  o.auth_token = config.token;
  o.max_retries = 0;  // count what the server answers, not what retries hide
  // Each client has its own channel, like separate actor processes.
  captioner_service::CaptionClient client(captioner_service::CreateCaptionChannel(config.target),
                                          o);
  Rng rng(MixSeed(config.seed, static_cast<uint64_t>(index)));
  const captioner_service::CaptionSettings settings;
  std::vector<captioner_service::Image> images(config.per_request);
  while (absl::Now() < end) {
    for (captioner_service::Image& image : images)
      image = FrameFor(rng.Uniform(config.distinct), config.image_size);
    const absl::Time t0 = absl::Now();
    absl::StatusOr<std::vector<captioner_service::CaptionResult>> out =
        client.Caption(images, settings);
    const double ms = absl::ToDoubleMilliseconds(absl::Now() - t0);
    const absl::StatusCode code = RecordCall(config, images, out, ms, tally);
    // Pause a random part of --busy-backoff-ms so the clients do not come back in lockstep.
    if (code == absl::StatusCode::kResourceExhausted && config.busy_backoff_ms > 0) {
      absl::SleepFor(absl::Milliseconds(rng.UniformReal(0.5, 1.0) *
                                        static_cast<double>(config.busy_backoff_ms)));
    }
  }
}

// One thread per client until `end`; client c counts into tallies[c].
void RunClients(const LoadConfig& config, absl::Time end, std::vector<ClientTally>& tallies) {
  std::vector<std::thread> threads;
  threads.reserve(config.clients);
  for (int c = 0; c < config.clients; ++c) {
    threads.emplace_back([&config, end, &tallies, c] { RunClient(config, c, end, tallies[c]); });
  }
  for (std::thread& t : threads) t.join();
}

// All clients' tallies in one; the first unexpected error is the lowest-numbered client's.
ClientTally MergeTallies(const std::vector<ClientTally>& tallies) {
  ClientTally total;
  for (const ClientTally& t : tallies) {
    for (const auto& [name, n] : t.by_status) total.by_status[name] += n;
    total.ok_latency_ms.insert(total.ok_latency_ms.end(), t.ok_latency_ms.begin(),
                               t.ok_latency_ms.end());
    total.images_ok += t.images_ok;
    total.cached += t.cached;
    total.wrong_captions += t.wrong_captions;
    if (total.first_unexpected.empty()) total.first_unexpected = t.first_unexpected;
  }
  return total;
}

struct CallCounts {
  int64_t calls = 0;
  int64_t unexpected = 0;  // neither OK, RESOURCE_EXHAUSTED nor DEADLINE_EXCEEDED
};

CallCounts CountCalls(const std::map<std::string, int64_t>& by_status) {
  CallCounts counts;
  for (const auto& [name, n] : by_status) {
    counts.calls += n;
    if (name != "OK" && name != "RESOURCE_EXHAUSTED" && name != "DEADLINE_EXCEEDED") {
      counts.unexpected += n;
    }
  }
  return counts;
}

// The clients' side of the report: calls, throughput, latency and memory. Reorders
// total.ok_latency_ms (the percentiles partition it).
json ClientReport(const LoadConfig& config, ClientTally& total, const CallCounts& counts,
                  double seconds, const std::vector<double>& rss_samples) {
  json report;
  report["target"] = config.in_process ? "in-process" : config.target;
  report["seconds"] = seconds;
  report["clients"] = config.clients;
  report["images_per_request"] = config.per_request;
  report["image_size"] = config.image_size;
  report["calls"] = counts.calls;
  report["calls_by_status"] = total.by_status;
  report["unexpected_calls"] = counts.unexpected;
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
  report["rss_process"] = config.server_pid > 0 ? absl::StrCat("server pid ", config.server_pid)
                                                : std::string("this process");
  report["rss_mib"] = {{"start", rss_samples.front()},
                       {"end", rss_samples.back()},
                       {"max", rss_max},
                       {"samples", rss_samples}};
  return report;
}

// The in-process server's side: its settings, and batching and cache figures from its metrics.
json ServerReport(const InProcessServer& local) {
  const std::string metrics = local.server->metrics_registry().Expose();
  const double batches = Sample(metrics, "viper_captioner_batches_total");
  return json{{"max_batch", local.options.max_batch},
              {"max_wait_us", absl::ToInt64Microseconds(local.options.max_wait)},
              {"max_queued_images", local.options.max_queued_images},
              {"batches", batches},
              {"mean_batch_size",
               batches > 0 ? Sample(metrics, "viper_captioner_batch_size_sum") / batches : 0.0},
              {"largest_batch", local.fake->largest_batch()},
              {"images_captioned", local.fake->images_captioned()},
              {"cache_hits", Sample(metrics, "viper_captioner_cache_hits_total")},
              {"cache_misses", Sample(metrics, "viper_captioner_cache_misses_total")},
              {"dropped_images", Sample(metrics, "viper_captioner_dropped_images_total")},
              {"mean_queue_wait_ms",
               1000 * Sample(metrics, "viper_captioner_queue_wait_seconds_sum") /
                   std::max(1.0, Sample(metrics, "viper_captioner_queue_wait_seconds_count"))}};
}

// Prints the report and, with --output, writes it to that file too.
absl::Status EmitReport(const json& report, const std::string& output) {
  const std::string text = report.dump(2);
  std::cout << text << std::endl;
  if (!output.empty()) {
    std::ofstream out(output);
    out << text << "\n";
    if (!out) return absl::UnavailableError(absl::StrCat("cannot write ", output));
  }
  return absl::OkStatus();
}

}  // namespace

int CaptionLoadTest(const Args& args) {
  ArgParser p("bench captioner-load",
              "Concurrent clients call a CaptionerService for --seconds; prints JSON with calls by "
              "status, latency p50/p99, throughput, batch sizes and VmRSS (start, end, max). "
              "Without --target the server runs in-process around a fake captioner.");
  AddLoadTestFlags(p);
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  if (absl::Status ranges = CheckFlagRanges(p); !ranges.ok()) return Fail(ranges);
  LoadConfig config = LoadConfigFromFlags(p);

  InProcessServer local;
  if (config.in_process) {
    if (absl::Status started = StartInProcessServer(p, config, local); !started.ok()) {
      return Fail(started);
    }
  } else if (!p.GetString("auth-token-file").empty()) {
    absl::StatusOr<std::string> token = ReadToken(p.GetString("auth-token-file"));
    if (!token.ok()) return Fail(token.status());
    config.token = *std::move(token);
  }

  RssSampler rss(RssStatusFile(config));
  std::vector<ClientTally> tallies(config.clients);
  const absl::Time start = absl::Now();
  RunClients(config, start + config.run_for, tallies);
  const absl::Duration elapsed = absl::Now() - start;
  const std::vector<double> rss_samples = rss.Stop();

  ClientTally total = MergeTallies(tallies);
  const CallCounts counts = CountCalls(total.by_status);
  json report = ClientReport(config, total, counts, absl::ToDoubleSeconds(elapsed), rss_samples);
  if (config.in_process) {
    report["server"] = ServerReport(local);
    local.server->Shutdown();
  }
  if (absl::Status written = EmitReport(report, p.GetString("output")); !written.ok()) {
    return Fail(written);
  }
  if (counts.unexpected > 0 || total.wrong_captions > 0) {
    std::fprintf(stderr, "viper: %lld unexpected calls, %lld wrong captions\n",
                 static_cast<long long>(counts.unexpected),
                 static_cast<long long>(total.wrong_captions));
    return 1;
  }
  return 0;
}

}  // namespace viper::bench
