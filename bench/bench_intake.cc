// viper bench intake: what one learner process takes from many actors. Synthetic actors (threads
// with a channel each, realistic episodes: 30 steps, 30 candidates of ~8 tokens, 60-word
// captions; no model) submit to a learner process (this binary with --serve-learner: the real
// EpisodeIntake with fdatasync, LearnerServer and WeightPublisher, without the training loop);
// then synthetic weight watchers (the real WatchWeights stream, messages counted, not parsed or
// assembled; in one process per core) receive one Mistral-7B-sized LoRA version, next to a raw
// TCP fan-out of the same bytes from another process on the same loopback (the bandwidth limit),
// sent once from a buffer the version's size and once from a 1 MiB buffer that stays in cache.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/synchronization/barrier.h"
#include "absl/synchronization/blocking_counter.h"
#include "absl/synchronization/mutex.h"
#include "actor/learner_client.h"
#include "grpcpp/impl/rpc_method.h"
#include "grpcpp/support/byte_buffer.h"
#include "grpcpp/support/client_callback.h"
#include "grpcpp/support/sync_stream.h"
#include "bench/bench_commands.h"
#include "bench/mistral_lora.h"
#include "common/file_io.h"
#include "common/proc_stats.h"
#include "learner/service/episode_intake.h"
#include "learner/service/learner_server.h"
#include "learner/service/weight_publisher.h"
#include "nlohmann/json.hpp"
#include "protocol/episode_codec.h"
#include "protocol/weight_chunks.h"
#include "supervisor/process.h"

namespace viper::bench {
namespace {

namespace v1 = ::viper::learner::v1;
using Clock = std::chrono::steady_clock;

double SecondsSince(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

// --- the processes under test --------------------------------------------------------------------

std::atomic<int> publish_requests{0};

// The learner's intake and weight service as a process of its own; SIGUSR1 publishes the next
// Mistral-sized version, SIGTERM ends it.
int ServeLearner(const std::string& dir, const std::string& port_file) {
  sigset_t signals;
  sigemptyset(&signals);
  sigaddset(&signals, SIGUSR1);
  sigaddset(&signals, SIGTERM);
  sigaddset(&signals, SIGINT);
  pthread_sigmask(SIG_BLOCK, &signals, nullptr);  // before gRPC's threads, so only sigwait sees them
  auto intake = learner::EpisodeIntake::Open(dir, 0);
  if (!intake.ok()) return Fail(intake.status());
  learner::WeightPublisher publisher;
  int64_t version = 0;
  if (auto s = publisher.Publish(Mistral7bLora(version)); !s.ok()) return Fail(s);
  learner::LearnerServerOptions so;
  so.intake = intake->get();
  so.publisher = &publisher;
  auto server = learner::StartLearnerServer(so);
  if (!server.ok()) return Fail(server.status());
  if (auto s = WriteFileAtomically(port_file, absl::StrCat((*server)->port(), "\n")); !s.ok()) return Fail(s);
  for (int sig = 0; sigwait(&signals, &sig) == 0 && sig == SIGUSR1;) {
    if (auto s = publisher.Publish(Mistral7bLora(++version)); !s.ok()) return Fail(s);
  }
  (*server)->Shutdown();
  return 0;
}

// The bandwidth limit: each connection gets `bytes` bytes, a thread per connection, as a plain
// TCP server would send them. The first byte a receiver sends picks the source: 'v' the version's
// serialized chunks from one buffer of the version's size (the memory the learner sends from),
// 'c' one 1 MiB buffer sent again and again (it stays in the CPU's cache, which no sender of a
// 109 MB version has: the figure an earlier baseline used).
int ServeRaw(int64_t bytes, const std::string& port_file) {
  const int listener = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  socklen_t length = sizeof(address);
  if (bind(listener, reinterpret_cast<sockaddr*>(&address), length) != 0 || listen(listener, 1024) != 0 ||
      getsockname(listener, reinterpret_cast<sockaddr*>(&address), &length) != 0) {
    return Fail(absl::UnavailableError("raw sender: cannot listen on loopback"));
  }
  static const std::string cached(1 << 20, 'w');
  static const std::string version = [] {
    std::string all;
    protocol::ForEachWeightsChunk(Mistral7bLora(1), protocol::kMaxWeightsChunkBytes, [&](const v1::WeightsChunk& c) {
      all += c.SerializeAsString();
      return true;
    });
    return all;
  }();
  if (auto s = WriteFileAtomically(port_file, absl::StrCat(ntohs(address.sin_port), "\n")); !s.ok()) return Fail(s);
  while (true) {
    const int fd = accept(listener, nullptr, nullptr);
    if (fd < 0) continue;
    std::thread([fd, bytes] {
      char source;
      if (read(fd, &source, 1) == 1) {
        const std::string& buffer = source == 'v' ? version : cached;
        for (int64_t sent = 0; sent < bytes;) {
          const size_t at = static_cast<size_t>(sent % static_cast<int64_t>(buffer.size()));
          const ssize_t n = write(fd, buffer.data() + at,
                                  static_cast<size_t>(std::min<int64_t>(bytes - sent, buffer.size() - at)));
          if (n <= 0) break;
          sent += n;
        }
      }
      close(fd);
    }).detach();
  }
}

// --- the client side ---------------------------------------------------------------------------

std::string Words(int n, absl::string_view word) {
  std::string s;
  for (int i = 0; i < n; ++i) absl::StrAppend(&s, i ? " " : "", word, i % 7);
  return s;
}

protocol::Episode SyntheticEpisode(int actor, uint64_t seq) {
  protocol::Episode e;
  e.id = {absl::StrCat("actor-", actor), 1, seq};
  e.task_type = "pick_and_place_simple";
  e.game = "bench";
  for (int t = 0; t < 30; ++t) {
    protocol::StepRecord step;
    step.goal = "put a clean mug in the coffeemachine";
    step.description = Words(60, "object");
    for (int k = 0; k < 5; ++k) step.past_actions.push_back("go to countertop 1");
    for (int k = 0; k < 30; ++k) step.candidates.push_back(absl::StrCat("take mug ", k, " from countertop 1 now"));
    step.chosen = t % 30;
    step.behaviour_logp = -1.5f;
    step.done = t == 29;
    e.steps.push_back(std::move(step));
  }
  return e;
}

int64_t RssBytesOf(pid_t pid) {
  std::ifstream status(absl::StrCat("/proc/", pid, "/status"));
  for (std::string line; std::getline(status, line);) {
    if (line.rfind("VmRSS:", 0) == 0) return std::stoll(line.substr(6)) * 1024;
  }
  return 0;
}

// Samples a process's RSS every 100 ms while alive.
class RssSampler {
 public:
  explicit RssSampler(pid_t pid) : thread_([this, pid] {
      while (!done_.load()) {
        const int64_t rss = RssBytesOf(pid);
        {
          absl::MutexLock lock(&mu_);
          max_ = std::max(max_, rss);
          last_ = rss;
        }
        std::this_thread::sleep_for(std::chrono::milliseconds(100));
      }
    }) {}
  ~RssSampler() { Stop(); }
  void Stop() {
    done_.store(true);
    if (thread_.joinable()) thread_.join();
  }
  nlohmann::json Json() {
    absl::MutexLock lock(&mu_);
    return {{"learner_rss_mib_max", max_ / 1048576.0}, {"learner_rss_mib_end", last_ / 1048576.0}};
  }

 private:
  absl::Mutex mu_;
  int64_t max_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t last_ ABSL_GUARDED_BY(mu_) = 0;
  std::atomic<bool> done_{false};
  std::thread thread_;
};

double Percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<size_t>(q * v.size()))];
}

// N actors, each submitting one episode per call for `seconds`.
nlohmann::json RunIntake(const std::string& target, pid_t learner, int actors, double seconds, uint64_t* next_seq) {
  RssSampler rss(learner);
  std::vector<std::vector<double>> latency_ms(actors);
  std::atomic<int64_t> accepted{0}, failed{0};
  const uint64_t first_seq = *next_seq;
  absl::Barrier* start = new absl::Barrier(actors + 1);
  std::vector<std::thread> threads;
  Clock::time_point t0;
  for (int a = 0; a < actors; ++a) {
    threads.emplace_back([&, a] {
      auto stub = v1::LearnerService::NewStub(actor::CreateLearnerChannel(target));
      // The request is built outside the timed call, as an actor's outbox builds it before sending.
      v1::SubmitRequest request;
      request.set_protocol_version(protocol::kLearnerProtocolVersion);
      protocol::ToProto(SyntheticEpisode(a, first_seq), request.add_episodes());
      if (start->Block()) delete start;
      for (uint64_t seq = first_seq; SecondsSince(t0) < seconds; ++seq) {
        request.mutable_episodes(0)->mutable_id()->set_seq(seq);
        grpc::ClientContext context;
        context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
        v1::SubmitResponse response;
        const auto c0 = Clock::now();
        const grpc::Status status = stub->SubmitEpisodes(&context, request, &response);
        latency_ms[a].push_back(SecondsSince(c0) * 1000);
        if (status.ok() && response.acks_size() == 1 && response.acks(0).status() == v1::Ack::ACCEPTED) {
          accepted.fetch_add(1);
        } else {
          failed.fetch_add(1);
        }
      }
    });
  }
  t0 = Clock::now() + std::chrono::milliseconds(200);  // channels connect first
  if (start->Block()) delete start;
  std::this_thread::sleep_until(t0);
  for (auto& t : threads) t.join();
  const double elapsed = SecondsSince(t0);
  *next_seq = first_seq + 1000000;
  std::vector<double> all;
  for (auto& v : latency_ms) all.insert(all.end(), v.begin(), v.end());
  nlohmann::json out = {{"actors", actors}, {"seconds", elapsed}, {"episodes_accepted", accepted.load()},
                        {"calls_failed", failed.load()}, {"episodes_per_second", accepted.load() / elapsed},
                        {"submit_p50_ms", Percentile(all, 0.5)}, {"submit_p99_ms", Percentile(all, 0.99)}};
  rss.Stop();
  out.update(rss.Json());
  return out;
}

int64_t NowNanos() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now().time_since_epoch()).count();
}

// One synthetic watcher: a WatchWeights stream on its own channel (its own connection, as an
// actor on another machine has), read as raw messages (no parse, no assembly, as the raw TCP
// receivers read) until one whole version (`version_wire_bytes`) has arrived. Callback API: a
// process of many watchers needs no thread per stream.
class SyntheticWatcher : public grpc::ClientReadReactor<grpc::ByteBuffer> {
 public:
  SyntheticWatcher(const std::string& target, int64_t have, int64_t version_wire_bytes, absl::BlockingCounter* done)
      : channel_(actor::CreateLearnerChannel(target, ChannelSecurity::Plaintext(), 4 << 20)),
        version_wire_bytes_(version_wire_bytes),
        done_(done) {
    request_.set_protocol_version(protocol::kLearnerProtocolVersion);
    request_.set_have_version(have);
    static const grpc::internal::RpcMethod kWatch("/viper.learner.v1.LearnerService/WatchWeights",
                                                  grpc::internal::RpcMethod::SERVER_STREAMING);
    grpc::internal::ClientCallbackReaderFactory<grpc::ByteBuffer>::Create(channel_.get(), kWatch, &context_,
                                                                          &request_, this);
    StartRead(&message_);
    StartCall();
  }
  int64_t finished_ns() const { return finished_ns_; }
  int64_t bytes() const { return bytes_; }

  void OnReadDone(bool ok) override {
    if (ok) bytes_ += static_cast<int64_t>(message_.Length());
    message_.Clear();
    if (ok && bytes_ < version_wire_bytes_) {
      StartRead(&message_);
      return;
    }
    finished_ns_ = NowNanos();
    context_.TryCancel();
  }
  void OnDone(const grpc::Status& status) override {
    if (bytes_ < version_wire_bytes_) {
      std::cerr << "watcher: the stream ended after " << bytes_ << " of " << version_wire_bytes_
                << " bytes: code " << status.error_code() << " " << status.error_message() << std::endl;
    }
    done_->DecrementCount();
  }

 private:
  std::shared_ptr<grpc::Channel> channel_;
  grpc::ClientContext context_;
  v1::WatchRequest request_;
  grpc::ByteBuffer message_;
  const int64_t version_wire_bytes_;
  absl::BlockingCounter* const done_;
  int64_t finished_ns_ = 0, bytes_ = 0;
};

// A process of `watchers` synthetic watchers holding `have`, as actors on other machines would
// hold them. Writes `ready_file` once every stream is started, then, when every stream has its
// version, one line per stream to `result_file`: the steady clock's nanoseconds at its last chunk
// and its bytes.
int ServeWatchers(const std::string& target, int watchers, int64_t have, int64_t version_wire_bytes,
                  const std::string& ready_file, const std::string& result_file) {
  actor::KeepFreedReceiveBuffers();  // as an actor process does
  absl::BlockingCounter done(watchers);
  std::vector<std::unique_ptr<SyntheticWatcher>> streams;
  for (int w = 0; w < watchers; ++w) {
    streams.push_back(std::make_unique<SyntheticWatcher>(target, have, version_wire_bytes, &done));
  }
  if (auto s = WriteFileAtomically(ready_file, "ready\n"); !s.ok()) return Fail(s);
  done.Wait();
  std::string lines;
  for (const auto& w : streams) absl::StrAppend(&lines, w->finished_ns(), " ", w->bytes(), "\n");
  if (auto s = WriteFileAtomically(result_file, lines); !s.ok()) return Fail(s);
  return 0;
}

// W watchers already holding `have`, spread over `max_processes` processes (one gRPC client
// process reads all its connections through about one core's worth of poller, where actors on
// their own machines each have their own; the raw receivers' threads use every core); SIGUSR1 makes the learner publish have+1; the time until every
// watcher has its last chunk. What is measured is the learner's delivery: on one machine the
// receivers share the learner's cores.
absl::StatusOr<nlohmann::json> RunBroadcast(const std::string& target, pid_t learner, int watchers, int64_t have,
                                            int64_t version_wire_bytes, const std::string& dir, int max_processes) {
  RssSampler rss(learner);
  const int processes = std::max(1, std::min(watchers, max_processes));
  struct Child {
    pid_t pid;
    std::string ready, result;
  };
  std::vector<Child> children;
  for (int i = 0; i < processes; ++i) {
    const int streams = watchers / processes + (i < watchers % processes ? 1 : 0);
    const std::string stem = absl::StrCat(dir, "/watchers-", watchers, "-", i);
    children.push_back({supervisor::SpawnSelf({"viper", "bench", "intake", "--serve-watchers", absl::StrCat(streams),
                                               "--target", target, "--have", absl::StrCat(have), "--wire-bytes",
                                               absl::StrCat(version_wire_bytes), "--port-file", stem + ".ready",
                                               "--result-file", stem + ".result"},
                                              stem + ".log"),
                        stem + ".ready", stem + ".result"});
  }
  for (const Child& c : children) {
    for (int waited_ms = 0; !std::filesystem::exists(c.ready); waited_ms += 20) {
      if (waited_ms > 120000 || waitpid(c.pid, nullptr, WNOHANG) == c.pid) {
        for (const Child& k : children) kill(k.pid, SIGKILL);
        return absl::UnavailableError(absl::StrCat("a watcher process did not open its streams: see ", c.ready, ".log"));
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
  }
  // Every stream open and waiting (the server has no version above `have` to send yet).
  std::this_thread::sleep_for(std::chrono::milliseconds(500 + watchers * 5));
  const int64_t t0 = NowNanos();
  kill(learner, SIGUSR1);
  int64_t last_ns = t0, data_bytes = 0;
  for (const Child& c : children) {
    int status = 0;
    waitpid(c.pid, &status, 0);
    absl::StatusOr<std::string> text = ReadTextFile(c.result);
    if (!WIFEXITED(status) || WEXITSTATUS(status) != 0 || !text.ok()) {
      return absl::InternalError(absl::StrCat("a watcher process failed (see ", c.result, ".log)"));
    }
    for (absl::string_view line : absl::StrSplit(*text, '\n', absl::SkipEmpty())) {
      std::vector<std::string> fields = absl::StrSplit(line, ' ');
      const int64_t received = std::stoll(fields[1]);
      if (received < version_wire_bytes) {  // its stream ended early: no delivery to time
        return absl::InternalError(absl::StrCat("a watcher received ", received, " of ", version_wire_bytes,
                                                " bytes (see ", c.result, ".log)"));
      }
      last_ns = std::max<int64_t>(last_ns, std::stoll(fields[0]));
      data_bytes += received;
    }
  }
  rss.Stop();
  const double seconds = (last_ns - t0) / 1e9;
  nlohmann::json out = {{"watchers", watchers}, {"watcher_processes", processes}, {"seconds", seconds},
                        {"wire_bytes_per_watcher", data_bytes / watchers},
                        {"gbit_per_s", data_bytes * 8.0 / seconds / 1e9}};
  out.update(rss.Json());
  return out;
}

// The same fan-out as raw TCP from the raw sender process; `source` as ServeRaw reads it.
nlohmann::json RunRawFanOut(int port, int watchers, int64_t bytes, char source) {
  std::vector<int> fds(watchers, -1);
  for (int w = 0; w < watchers; ++w) {
    fds[w] = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in address{};
    address.sin_family = AF_INET;
    address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    address.sin_port = htons(static_cast<uint16_t>(port));
    (void)connect(fds[w], reinterpret_cast<sockaddr*>(&address), sizeof(address));
  }
  std::atomic<int64_t> received{0};
  const Clock::time_point t0 = Clock::now();
  std::vector<std::thread> threads;
  for (int w = 0; w < watchers; ++w) {
    threads.emplace_back([&, w] {
      std::vector<char> buffer(1 << 20);
      if (write(fds[w], &source, 1) != 1) return;
      for (ssize_t n; (n = read(fds[w], buffer.data(), buffer.size())) > 0;) received.fetch_add(n);
      close(fds[w]);
    });
  }
  for (auto& t : threads) t.join();
  const double seconds = SecondsSince(t0);
  return {{"watchers", watchers}, {"seconds", seconds}, {"bytes_per_watcher", received.load() / watchers},
          {"gbit_per_s", received.load() * 8.0 / seconds / 1e9}};
}

absl::StatusOr<int> WaitForPortFile(const std::string& path, pid_t child) {
  for (int i = 0; i < 600; ++i) {
    if (auto text = ReadTextFile(path); text.ok() && !text->empty()) return std::stoi(*text);
    if (waitpid(child, nullptr, WNOHANG) == child) return absl::InternalError("the benchmark's server process exited");
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  return absl::DeadlineExceededError(absl::StrCat("no port in ", path, " after 60 s"));
}

std::vector<int> Counts(const std::string& list) {
  std::vector<int> out;
  for (absl::string_view s : absl::StrSplit(list, ',', absl::SkipEmpty())) out.push_back(std::stoi(std::string(s)));
  return out;
}

void StopChild(pid_t pid) {
  kill(pid, SIGTERM);
  waitpid(pid, nullptr, 0);
}

}  // namespace

int BenchIntake(const Args& args) {
  ArgParser p("bench intake",
              "Episodes/s, SubmitEpisodes latency and learner RSS with 1..256 synthetic actors against one "
              "learner process; delivery time of a Mistral-7B-sized LoRA version (27.3M parameters) to "
              "8..256 watchers next to a raw TCP fan-out of the same bytes on the same loopback.");
  p.AddString("actors", "1,8,64,256", "synthetic actor counts");
  p.AddString("watchers", "8,64,256", "weight watcher counts");
  p.AddDouble("seconds", 10, "submitting time per actor count");
  p.AddString("serve-learner", "", "(internal) run the learner side in this folder");
  p.AddString("serve-raw", "", "(internal) run the raw TCP sender; the port goes to --port-file");
  p.AddInt("raw-bytes", 0, "(internal) bytes the raw sender sends per connection");
  p.AddString("port-file", "", "(internal) where a server writes its port (watchers: that they are ready)");
  p.AddInt("watcher-processes", std::max(1u, std::thread::hardware_concurrency()),
           "processes the watchers are spread over (default: one per core, as the raw receivers' threads use every core)");
  p.AddInt("serve-watchers", 0, "(internal) run this many weight watchers");
  p.AddString("target", "", "(internal) the learner the watchers watch");
  p.AddInt("have", 0, "(internal) the version the watchers hold");
  p.AddInt("wire-bytes", 0, "(internal) the serialized size of one version");
  p.AddString("result-file", "", "(internal) where the watchers write their finish times");
  p.AddBool("json", "print JSON");
  int code = 0;
  if (!ParseOrExit(p, args, &code)) return code;
  if (!p.GetString("serve-learner").empty()) return ServeLearner(p.GetString("serve-learner"), p.GetString("port-file"));
  if (!p.GetString("serve-raw").empty()) return ServeRaw(p.GetInt("raw-bytes"), p.GetString("port-file"));
  if (p.GetInt("serve-watchers") > 0) {
    return ServeWatchers(p.GetString("target"), static_cast<int>(p.GetInt("serve-watchers")), p.GetInt("have"),
                         p.GetInt("wire-bytes"), p.GetString("port-file"), p.GetString("result-file"));
  }

  const std::string dir = (std::filesystem::temp_directory_path() / absl::StrCat("viper-bench-intake-", getpid())).string();
  std::filesystem::create_directories(dir);
  const pid_t learner = supervisor::SpawnSelf(
      {"viper", "bench", "intake", "--serve-learner", dir + "/run", "--port-file", dir + "/learner.port"}, dir + "/learner.log");
  absl::StatusOr<int> port = WaitForPortFile(dir + "/learner.port", learner);
  if (!port.ok()) return Fail(port.status());
  const std::string target = absl::StrCat("127.0.0.1:", *port);
  nlohmann::json out;
  {
    v1::Episode probe;
    protocol::ToProto(SyntheticEpisode(0, 0), &probe);
    out["episode_bytes"] = probe.ByteSizeLong();
  }
  uint64_t seq = 0;
  for (int actors : Counts(p.GetString("actors"))) {
    nlohmann::json row = RunIntake(target, learner, actors, p.GetDouble("seconds"), &seq);
    if (!p.GetBool("json")) std::cerr << row.dump() << std::endl;
    out["intake"].push_back(row);
  }
  int64_t version_bytes = 0, wire_bytes = 0;
  {
    // The versions broadcast are 1, 2, 3: one byte of version in every chunk, which version 0
    // (the default, left out of the wire) would not have.
    const protocol::WeightSet set = Mistral7bLora(1);
    for (const auto& t : set.tensors) version_bytes += static_cast<int64_t>(t.bytes.size());
    protocol::ForEachWeightsChunk(set, protocol::kMaxWeightsChunkBytes, [&](const v1::WeightsChunk& c) {
      wire_bytes += static_cast<int64_t>(c.ByteSizeLong());
      return true;
    });
  }
  const pid_t raw = supervisor::SpawnSelf({"viper", "bench", "intake", "--serve-raw", "1", "--raw-bytes",
                                           absl::StrCat(wire_bytes), "--port-file", dir + "/raw.port"},
                                          dir + "/raw.log");
  absl::StatusOr<int> raw_port = WaitForPortFile(dir + "/raw.port", raw);
  if (!raw_port.ok()) return Fail(raw_port.status());
  out["lora_parameters"] = version_bytes / 4;
  out["bytes_per_version"] = version_bytes;
  out["wire_bytes_per_version"] = wire_bytes;
  int64_t have = 0;
  for (int watchers : Counts(p.GetString("watchers"))) {
    absl::StatusOr<nlohmann::json> grpc_row = RunBroadcast(target, learner, watchers, have++, wire_bytes, dir,
                                                               static_cast<int>(p.GetInt("watcher-processes")));
    if (!grpc_row.ok()) return Fail(grpc_row.status());
    nlohmann::json raw_row = RunRawFanOut(*raw_port, watchers, wire_bytes, 'v');
    nlohmann::json cached_row = RunRawFanOut(*raw_port, watchers, wire_bytes, 'c');
    const double grpc_gbit = (*grpc_row)["gbit_per_s"].get<double>();
    nlohmann::json row = {{"watchers", watchers},
                          {"grpc", *grpc_row},
                          {"raw_tcp", raw_row},
                          {"raw_tcp_cached_buffer", cached_row},
                          {"fraction_of_raw", grpc_gbit / raw_row["gbit_per_s"].get<double>()},
                          {"fraction_of_raw_cached_buffer", grpc_gbit / cached_row["gbit_per_s"].get<double>()}};
    if (!p.GetBool("json")) std::cerr << row.dump() << std::endl;
    out["broadcast"].push_back(row);
  }
  StopChild(raw);
  StopChild(learner);
  std::filesystem::remove_all(dir);
  std::cout << out.dump(p.GetBool("json") ? 1 : -1) << std::endl;
  return 0;
}

}  // namespace viper::bench
