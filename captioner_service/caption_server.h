// CaptionerService: a Captioner (Florence-2, or a fake) behind a gRPC server that batches images
// across callers.
//
// A Caption call is validated and decoded on its gRPC thread, looked up image by image in an LRU
// cache keyed by content hash (the model is frozen), and whatever is not cached goes into one
// bounded queue, image by image. A single worker thread takes up to max_batch queued images with
// identical CaptionSettings (waiting at most max_wait after the oldest one was queued), calls
// Captioner::Caption once for them, and completes every call whose images are all done. A call
// whose deadline passes is answered DEADLINE_EXCEEDED and its images that have not started leave
// the queue; a call that does not fit into the queue is answered RESOURCE_EXHAUSTED at once.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <list>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "common/tls_options.h"
#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "captioner_service/captioner.h"
#include "captioner_service/image_input.h"
#include "common/metrics/metrics.h"
#include "common/metrics/metrics_http_server.h"
#include "grpcpp/server.h"
#include "proto/captioner.grpc.pb.h"

namespace viper::captioner_service {

// The wire messages (package viper.captioner.v1).
namespace v1 = ::viper::captioner::v1;

inline constexpr uint32_t kCaptionProtocolVersion = 1;
inline constexpr size_t kMaxTaskBytes = 128;

struct CaptionServerOptions {
  std::string address = "127.0.0.1:0";  // "host:port"; port 0 picks a free one (see port())
  std::string metrics_address;          // non-empty: serve /metrics there ("127.0.0.1:0" works)
  // Where the metrics live; null: the server makes its own registry (see metrics_registry()).
  MetricsRegistry* metrics_registry = nullptr;
  std::string auth_token;  // non-empty: calls need metadata "authorization: Bearer <token>"
  TlsOptions tls;          // off: plaintext

  int max_batch = 16;                               // images per Captioner::Caption call
  absl::Duration max_wait = absl::Milliseconds(3);  // after the oldest queued image
  int max_queued_images = 256;                      // queued, not yet started; beyond: refused
  size_t cache_capacity = 16384;                    // captions kept; 0 turns the cache off

  int max_images_per_request = 64;
  ImageLimits image_limits;  // 2048 x 2048 by default
  int max_new_tokens = 1024;
  int max_num_beams = 8;

  int max_receive_message_bytes = 64 << 20;  // 64 raw 300x300 frames are ~17 MiB
  int max_send_message_bytes = 16 << 20;
  // gRPC threads; each call waiting for its batch holds one. Beyond this gRPC refuses calls with
  // RESOURCE_EXHAUSTED instead of starting more threads.
  int max_threads = 256;
  // Shutdown() waits this long for in-flight calls, then cancels the rest.
  absl::Duration shutdown_grace = absl::Seconds(10);

  absl::Status Validate() const;
};

// The service's Prometheus metrics, registered once per registry (re-registering the same
// families on a shared registry returns the existing ones).
struct CaptionMetrics {
  CounterFamily* requests = nullptr;  // label "code": OK, INVALID_ARGUMENT, ...
  Counter* images = nullptr;          // images in calls that passed validation
  Counter* cache_hits = nullptr;
  Counter* cache_misses = nullptr;
  Counter* dropped_images = nullptr;  // left the queue unstarted (deadline, cancel, failure)
  Counter* batches = nullptr;
  Counter* batch_failures = nullptr;
  Gauge* queue_depth = nullptr;  // queued images
  Gauge* cache_entries = nullptr;
  Histogram* batch_size = nullptr;
  Histogram* queue_wait_seconds = nullptr;  // per image: queued -> its batch starts
  Histogram* batch_seconds = nullptr;       // per Captioner::Caption call
  Histogram* latency_seconds = nullptr;     // per successful call, end to end on the server

  static absl::StatusOr<CaptionMetrics> Register(MetricsRegistry& registry);
};

// Cache key: SHA-256 over the model id, the settings and the decoded image (size + RGB bytes),
// each length-prefixed so no two different inputs share a byte stream.
std::string CaptionCacheKey(const Image& image, const CaptionSettings& settings,
                            absl::string_view model_id);
// Settings that produce the same captions map to the same key; batches never mix keys.
std::string SettingsKey(const CaptionSettings& settings);

// Thread-safe LRU map from cache key to caption.
class CaptionCache {
 public:
  explicit CaptionCache(size_t capacity);
  CaptionCache(const CaptionCache&) = delete;
  CaptionCache& operator=(const CaptionCache&) = delete;

  // Marks the entry most recently used.
  std::optional<std::string> Get(absl::string_view key);
  // Inserts or refreshes; evicts the least recently used entry beyond capacity.
  void Put(absl::string_view key, std::string caption);
  size_t size() const;
  size_t capacity() const { return capacity_; }

 private:
  struct Entry {
    std::string key;
    std::string caption;
  };
  const size_t capacity_;
  mutable absl::Mutex mu_;
  std::list<Entry> entries_ ABSL_GUARDED_BY(mu_);  // most recently used first
  // Keys point into entries_, whose nodes never move.
  absl::flat_hash_map<absl::string_view, std::list<Entry>::iterator> index_ ABSL_GUARDED_BY(mu_);
};

struct BatcherOptions {
  int max_batch = 16;
  absl::Duration max_wait = absl::Milliseconds(3);
  int max_queued_images = 256;
};

struct CaptionJob {
  Image image;
  std::string cache_key;  // where the caption goes in the cache; empty: not cached
};

// The queue and its worker thread. Thread-safe; Caption blocks its caller.
class Batcher {
 public:
  // `cache` may be null and must outlive the batcher.
  Batcher(BatcherOptions options, std::shared_ptr<Captioner> captioner, CaptionMetrics metrics,
          CaptionCache* cache);
  ~Batcher();  // Stop()
  Batcher(const Batcher&) = delete;
  Batcher& operator=(const Batcher&) = delete;

  // Queues the jobs and waits until all are captioned; captions in job order. Errors:
  // RESOURCE_EXHAUSTED (not enough room in the queue; nothing queued), DEADLINE_EXCEEDED at
  // `deadline`, CANCELLED when `cancelled` (polled while waiting) says so, UNAVAILABLE after
  // Stop(), or the captioner's error for a batch holding one of the jobs.
  absl::StatusOr<std::vector<std::string>> Caption(std::vector<CaptionJob> jobs,
                                                   const CaptionSettings& settings,
                                                   absl::Time deadline,
                                                   const std::function<bool()>& cancelled = {});

  // Refuses new work, captions everything still queued, then ends the worker. Idempotent.
  void Stop();

  int queued_images() const;
  const BatcherOptions& options() const { return options_; }

 private:
  struct Request;
  struct Pending {
    std::shared_ptr<Request> request;
    int index = 0;
    absl::Time enqueued;
  };

  void WorkerLoop();
  // Blocks until a batch is due and moves it out of the queue (it may come out empty when all
  // its candidates had expired). False once stopping with an empty queue.
  bool NextBatch(std::vector<Pending>* batch);
  void RunBatch(const std::vector<Pending>& batch);
  // Drops the request's images that have not started; returns how many.
  int RemoveQueued(const Request* request) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void UpdateQueueDepth() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  const BatcherOptions options_;
  const std::shared_ptr<Captioner> captioner_;
  const CaptionMetrics metrics_;
  CaptionCache* const cache_;

  mutable absl::Mutex mu_;
  absl::CondVar work_cv_;  // the worker waits here for images or for its batch to fill
  std::list<Pending> queue_ ABSL_GUARDED_BY(mu_);
  absl::flat_hash_map<std::string, int> queued_by_settings_ ABSL_GUARDED_BY(mu_);
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;

  absl::Mutex join_mu_;  // one Stop() joins; the others wait for it
  std::thread worker_ ABSL_GUARDED_BY(join_mu_);
};

// The gRPC service. Every request field is validated (INVALID_ARGUMENT naming the field); no
// request brings the server down or disturbs other callers.
class CaptionService final : public v1::CaptionerService::Service {
 public:
  // `options` must be valid (CaptionServerOptions::Validate) and `captioner` non-null.
  CaptionService(const CaptionServerOptions& options, std::shared_ptr<Captioner> captioner,
                 CaptionMetrics metrics);
  ~CaptionService() override;

  grpc::Status Caption(grpc::ServerContext* context, const v1::CaptionRequest* request,
                       v1::CaptionResponse* response) override;
  grpc::Status Health(grpc::ServerContext* context, const v1::HealthRequest* request,
                      v1::HealthResponse* response) override;

  // New calls get UNAVAILABLE from now on; queued work carries on.
  void StartDraining();
  // Captions what is still queued and stops the worker.
  void StopBatcher();

  const std::string& model_id() const { return model_id_; }
  Batcher& batcher() { return batcher_; }
  CaptionCache& cache() { return cache_; }

 private:
  absl::Status DoCaption(const grpc::ServerContext& context, const v1::CaptionRequest& request,
                         v1::CaptionResponse& response);
  absl::StatusOr<CaptionSettings> ParseSettings(const v1::CaptionRequest& request) const;

  const CaptionServerOptions options_;
  const std::shared_ptr<Captioner> captioner_;
  const std::string model_id_;  // read once: the model is frozen
  const CaptionMetrics metrics_;
  CaptionCache cache_;
  Batcher batcher_;
  std::atomic<bool> draining_{false};
};

class CaptionServer {
 public:
  // Validates the options, registers the metrics, and starts the gRPC server, the worker and,
  // when metrics_address is set, the /metrics server.
  static absl::StatusOr<std::unique_ptr<CaptionServer>> Start(const CaptionServerOptions& options,
                                                              std::shared_ptr<Captioner> captioner);

  ~CaptionServer();  // Shutdown()
  CaptionServer(const CaptionServer&) = delete;
  CaptionServer& operator=(const CaptionServer&) = delete;

  int port() const { return port_; }
  int metrics_port() const { return metrics_port_; }  // 0 without a /metrics server
  const std::string& model_id() const { return service_->model_id(); }
  MetricsRegistry& metrics_registry() { return *registry_; }
  CaptionService& service() { return *service_; }

  // Stops accepting calls, lets in-flight calls finish (cancelling any still running after
  // shutdown_grace), then stops the worker and the /metrics server. Idempotent; returns when done.
  void Shutdown();

 private:
  CaptionServer() = default;

  CaptionServerOptions options_;
  std::unique_ptr<MetricsRegistry> owned_registry_;
  MetricsRegistry* registry_ = nullptr;
  std::unique_ptr<CaptionService> service_;
  std::unique_ptr<grpc::Server> server_;
  std::unique_ptr<MetricsHttpServer> metrics_http_;
  int port_ = 0;
  int metrics_port_ = 0;
  absl::Mutex shutdown_mu_;
  bool shut_down_ ABSL_GUARDED_BY(shutdown_mu_) = false;
};

absl::StatusOr<std::unique_ptr<CaptionServer>> StartCaptionServer(
    const CaptionServerOptions& options, std::shared_ptr<Captioner> captioner);

}  // namespace viper::captioner_service
