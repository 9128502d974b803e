#include "captioner_service/caption_server.h"

#include <algorithm>
#include <chrono>
#include <exception>
#include <utility>

#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/time/clock.h"
#include "common/grpc/grpc_auth.h"
#include "common/grpc/server_setup.h"
#include "common/hash.h"
#include "common/status_macros.h"
#include "common/validation.h"

namespace viper::captioner_service {
namespace {

// While a caller waits for its batch, it looks this often whether its client went away.
constexpr absl::Duration kCancelPollInterval = absl::Milliseconds(50);
// gRPC carries a call's deadline as a relative timeout, so the server's copy ends later than the
// client's by the request's transit and queueing; the client then cancels first. A cancellation
// this close to the deadline is the deadline's, and is answered (and counted) as such.
constexpr absl::Duration kDeadlineSkew = absl::Milliseconds(250);
// A deadline this far out is "none" (gRPC reports a missing deadline as the end of time).
constexpr absl::Duration kNoDeadline = absl::Hours(24 * 365);

grpc::Status ToGrpcStatus(const absl::Status& status) {
  if (status.ok()) return grpc::Status::OK;
  // absl and gRPC share the canonical code numbering.
  return grpc::Status(static_cast<grpc::StatusCode>(status.code()), std::string(status.message()));
}

void HashField(Sha256& h, absl::string_view bytes) {
  const uint64_t n = bytes.size();
  h.Update(&n, sizeof(n));
  h.Update(bytes);
}

absl::Status CheckRange(int64_t value, int64_t lo, int64_t hi, absl::string_view field) {
  if (value < lo || value > hi) {
    return absl::InvalidArgumentError(
        absl::StrCat(field, " must be in ", lo, "..", hi, ", got ", value));
  }
  return absl::OkStatus();
}

absl::Time DeadlineOf(const grpc::ServerContext& context) {
  const absl::Time deadline = absl::FromChrono(context.deadline());
  return deadline - absl::Now() > kNoDeadline ? absl::InfiniteFuture() : deadline;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Options, metrics, keys

absl::Status CaptionServerOptions::Validate() const {
  if (address.empty()) return absl::InvalidArgumentError("address is empty");
  VIPER_RETURN_IF_ERROR(CheckRange(max_batch, 1, 4096, "max_batch"));
  if (max_wait < absl::ZeroDuration() || max_wait > absl::Seconds(10)) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_wait must be in 0..10s, got ", absl::FormatDuration(max_wait)));
  }
  VIPER_RETURN_IF_ERROR(CheckRange(max_images_per_request, 1, 1 << 20, "max_images_per_request"));
  // Otherwise a full-size request could never be queued.
  VIPER_RETURN_IF_ERROR(
      CheckRange(max_queued_images, max_images_per_request, 1 << 24, "max_queued_images"));
  // 16384^2 * 3 still fits the int that OpenCV and protobuf use for sizes.
  VIPER_RETURN_IF_ERROR(CheckRange(image_limits.max_width, 1, 16384, "image_limits.max_width"));
  VIPER_RETURN_IF_ERROR(CheckRange(image_limits.max_height, 1, 16384, "image_limits.max_height"));
  VIPER_RETURN_IF_ERROR(CheckRange(max_new_tokens, 1, 1 << 20, "max_new_tokens"));
  VIPER_RETURN_IF_ERROR(CheckRange(max_num_beams, 1, 1024, "max_num_beams"));
  if (max_receive_message_bytes < 1024 || max_send_message_bytes < 1024) {
    return absl::InvalidArgumentError("max_receive/send_message_bytes must be >= 1024");
  }
  VIPER_RETURN_IF_ERROR(CheckRange(max_threads, 4, 1 << 16, "max_threads"));
  if (shutdown_grace < absl::ZeroDuration()) {
    return absl::InvalidArgumentError("shutdown_grace must not be negative");
  }
  // The token travels in a header, where spaces and control characters do not survive.
  return CheckPrintableToken(auth_token, "auth_token");
}

absl::StatusOr<CaptionMetrics> CaptionMetrics::Register(MetricsRegistry& registry) {
  CaptionMetrics m;
  // 0.5 ms .. ~16 s covers a cache hit up to a long beam search on a full batch.
  const std::vector<double> seconds = ExponentialBuckets(0.0005, 2, 16);
  VIPER_ASSIGN_OR_RETURN(
      m.requests, registry.AddCounter("viper_captioner_requests_total",
                                      "Caption calls answered, by gRPC status code.", {"code"}));
  VIPER_ASSIGN_OR_RETURN(
      CounterFamily * images,
      registry.AddCounter("viper_captioner_images_total", "Images in valid Caption calls."));
  VIPER_ASSIGN_OR_RETURN(CounterFamily * hits,
                         registry.AddCounter("viper_captioner_cache_hits_total",
                                             "Images answered from the caption cache."));
  VIPER_ASSIGN_OR_RETURN(
      CounterFamily * misses,
      registry.AddCounter(
          "viper_captioner_cache_misses_total",
          "Cache lookups that missed (looked up before the queue check, so calls then "
          "refused as queue full count too)."));
  VIPER_ASSIGN_OR_RETURN(
      CounterFamily * dropped,
      registry.AddCounter("viper_captioner_dropped_images_total",
                          "Queued images removed before captioning (deadline, cancel, failure)."));
  VIPER_ASSIGN_OR_RETURN(
      CounterFamily * batches,
      registry.AddCounter("viper_captioner_batches_total", "Captioner calls (one per batch)."));
  VIPER_ASSIGN_OR_RETURN(CounterFamily * failures,
                         registry.AddCounter("viper_captioner_batch_failures_total",
                                             "Captioner calls that returned an error."));
  VIPER_ASSIGN_OR_RETURN(
      GaugeFamily * depth,
      registry.AddGauge("viper_captioner_queue_depth", "Images queued, not yet in a batch."));
  VIPER_ASSIGN_OR_RETURN(GaugeFamily * entries, registry.AddGauge("viper_captioner_cache_entries",
                                                                  "Captions held in the cache."));
  VIPER_ASSIGN_OR_RETURN(
      HistogramFamily * batch_size,
      registry.AddHistogram("viper_captioner_batch_size", "Images per captioner call.",
                            ExponentialBuckets(1, 2, 13)));
  VIPER_ASSIGN_OR_RETURN(
      HistogramFamily * wait,
      registry.AddHistogram("viper_captioner_queue_wait_seconds",
                            "Per image: time from queueing to the start of its batch.", seconds));
  VIPER_ASSIGN_OR_RETURN(HistogramFamily * batch_seconds,
                         registry.AddHistogram("viper_captioner_batch_seconds",
                                               "Time of one captioner call.", seconds));
  VIPER_ASSIGN_OR_RETURN(
      HistogramFamily * latency,
      registry.AddHistogram("viper_captioner_request_latency_seconds",
                            "Successful Caption calls, arrival to answer, on the server.",
                            seconds));
  m.images = images->Get();
  m.cache_hits = hits->Get();
  m.cache_misses = misses->Get();
  m.dropped_images = dropped->Get();
  m.batches = batches->Get();
  m.batch_failures = failures->Get();
  m.queue_depth = depth->Get();
  m.cache_entries = entries->Get();
  m.batch_size = batch_size->Get();
  m.queue_wait_seconds = wait->Get();
  m.batch_seconds = batch_seconds->Get();
  m.latency_seconds = latency->Get();
  return m;
}

std::string SettingsKey(const CaptionSettings& s) {
  // %a prints the double exactly, so 1.08 and 1.0800000001 stay apart.
  return absl::StrFormat("%d:%s|%d|%d|%a|%d", s.task.size(), s.task, s.max_new_tokens, s.num_beams,
                         s.repetition_penalty, s.no_repeat_ngram_size);
}

std::string CaptionCacheKey(const Image& image, const CaptionSettings& settings,
                            absl::string_view model_id) {
  Sha256 h;
  HashField(h, "viper.captioner.cache.v1");
  HashField(h, model_id);
  HashField(h, SettingsKey(settings));
  HashField(h, absl::StrCat(image.width, "x", image.height));
  HashField(h, image.rgb);
  return h.HexDigest();
}

// ---------------------------------------------------------------------------------------------
// CaptionCache

CaptionCache::CaptionCache(size_t capacity) : capacity_(capacity) {}

std::optional<std::string> CaptionCache::Get(absl::string_view key) {
  absl::MutexLock lock(&mu_);
  auto it = index_.find(key);
  if (it == index_.end()) return std::nullopt;
  entries_.splice(entries_.begin(), entries_, it->second);
  return it->second->caption;
}

void CaptionCache::Put(absl::string_view key, std::string caption) {
  if (capacity_ == 0) return;
  absl::MutexLock lock(&mu_);
  auto it = index_.find(key);
  if (it != index_.end()) {
    it->second->caption = std::move(caption);
    entries_.splice(entries_.begin(), entries_, it->second);
    return;
  }
  entries_.push_front(Entry{std::string(key), std::move(caption)});
  index_.emplace(entries_.front().key, entries_.begin());
  if (entries_.size() > capacity_) {
    index_.erase(entries_.back().key);
    entries_.pop_back();
  }
}

size_t CaptionCache::size() const {
  absl::MutexLock lock(&mu_);
  return entries_.size();
}

// ---------------------------------------------------------------------------------------------
// Batcher

// One Caption call's share of the queue. Immutable after queueing except the fields guarded by
// the batcher's mutex.
struct Batcher::Request {
  std::vector<CaptionJob> jobs;
  CaptionSettings settings;
  std::string settings_key;
  absl::Time deadline;
  // Guarded by Batcher::mu_.
  std::vector<std::string> captions;
  int remaining = 0;
  absl::Status status;
  bool finished = false;  // all captioned, failed, or given up by the caller
  absl::CondVar done_cv;
};

Batcher::Batcher(BatcherOptions options, std::shared_ptr<Captioner> captioner,
                 CaptionMetrics metrics, CaptionCache* cache)
    : options_(options), captioner_(std::move(captioner)), metrics_(metrics), cache_(cache) {
  absl::MutexLock lock(&join_mu_);
  worker_ = std::thread([this] { WorkerLoop(); });
}

Batcher::~Batcher() { Stop(); }

void Batcher::Stop() {
  {
    absl::MutexLock lock(&mu_);
    stopping_ = true;
    work_cv_.SignalAll();
  }
  absl::MutexLock lock(&join_mu_);
  if (worker_.joinable()) worker_.join();
}

int Batcher::queued_images() const {
  absl::MutexLock lock(&mu_);
  return static_cast<int>(queue_.size());
}

void Batcher::UpdateQueueDepth() { metrics_.queue_depth->Set(static_cast<double>(queue_.size())); }

int Batcher::RemoveQueued(const Request* request) {
  int removed = 0;
  for (auto it = queue_.begin(); it != queue_.end();) {
    if (it->request.get() != request) {
      ++it;
      continue;
    }
    auto count = queued_by_settings_.find(request->settings_key);
    if (count != queued_by_settings_.end() && --count->second <= 0) {
      queued_by_settings_.erase(count);
    }
    it = queue_.erase(it);
    ++removed;
  }
  if (removed > 0) {
    metrics_.dropped_images->Increment(removed);
    UpdateQueueDepth();
  }
  return removed;
}

namespace {
absl::Status QueueFullError(int queued, int capacity, int needed) {
  return absl::ResourceExhaustedError(absl::StrCat("captioning queue is full (", queued, " of ", capacity,
                                                   " images queued, this request needs ", needed,
                                                   "); retry later"));
}
}  // namespace

absl::StatusOr<std::vector<std::string>> Batcher::Caption(std::vector<CaptionJob> jobs,
                                                          const CaptionSettings& settings,
                                                          absl::Time deadline,
                                                          const std::function<bool()>& cancelled) {
  if (jobs.empty()) return std::vector<std::string>{};
  const int n = static_cast<int>(jobs.size());
  if (n > options_.max_queued_images) {
    return absl::ResourceExhaustedError(
        absl::StrCat("the request has ", n, " uncached images, more than the queue holds (",
                     options_.max_queued_images, ")"));
  }
  auto request = std::make_shared<Request>();
  request->jobs = std::move(jobs);
  request->settings = settings;
  request->settings_key = SettingsKey(settings);
  request->deadline = deadline;
  request->captions.resize(n);
  request->remaining = n;

  absl::MutexLock lock(&mu_);
  if (stopping_) return absl::UnavailableError("the captioner service is shutting down");
  const absl::Time now = absl::Now();
  if (now >= deadline) return absl::DeadlineExceededError("deadline passed before queueing");
  const int queued = static_cast<int>(queue_.size());
  if (queued + n > options_.max_queued_images) return QueueFullError(queued, options_.max_queued_images, n);
  for (int i = 0; i < n; ++i) queue_.push_back(Pending{request, i, now});
  queued_by_settings_[request->settings_key] += n;
  UpdateQueueDepth();
  work_cv_.Signal();

  while (!request->finished) {
    absl::Time wake = deadline;
    if (cancelled) wake = std::min(wake, absl::Now() + kCancelPollInterval);
    request->done_cv.WaitWithDeadline(&mu_, wake);
    if (request->finished) break;
    const bool was_cancelled = cancelled && cancelled();
    const bool expired = absl::Now() >= deadline || (was_cancelled && absl::Now() >= deadline - kDeadlineSkew);
    if (!expired && !was_cancelled) continue;
    // Give up: images not started leave the queue; running ones finish and feed the cache.
    const int dropped = RemoveQueued(request.get());
    request->finished = true;
    const std::string detail =
        absl::StrCat(request->remaining, " of ", n, " images were not captioned yet (", dropped,
                     " still queued, now dropped)");
    return expired ? absl::DeadlineExceededError(absl::StrCat("deadline exceeded: ", detail))
                   : absl::CancelledError(absl::StrCat("call cancelled: ", detail));
  }
  if (!request->status.ok()) return request->status;
  return std::move(request->captions);
}

void Batcher::WorkerLoop() {
  std::vector<Pending> batch;
  while (NextBatch(&batch)) {
    RunBatch(batch);
    batch.clear();
  }
}

bool Batcher::NextBatch(std::vector<Pending>* batch) {
  absl::MutexLock lock(&mu_);
  for (;;) {
    if (queue_.empty()) {
      if (stopping_) return false;
      work_cv_.Wait(&mu_);
      continue;
    }
    const Pending& head = queue_.front();
    const absl::Time flush_at = head.enqueued + options_.max_wait;
    // When stopping, drain without waiting for batches to fill.
    if (stopping_ || queued_by_settings_[head.request->settings_key] >= options_.max_batch ||
        absl::Now() >= flush_at) {
      break;
    }
    work_cv_.WaitWithDeadline(&mu_, flush_at);
  }
  // The oldest image decides the settings; younger images with other settings wait their turn.
  const std::string key = queue_.front().request->settings_key;
  const absl::Time now = absl::Now();
  int taken_or_dropped = 0;
  for (auto it = queue_.begin();
       it != queue_.end() && static_cast<int>(batch->size()) < options_.max_batch;) {
    if (it->request->settings_key != key) {
      ++it;
      continue;
    }
    const Request& r = *it->request;
    if (r.finished || r.deadline <= now) {
      // Its caller has an answer already or will get DEADLINE_EXCEEDED; don't spend the model.
      metrics_.dropped_images->Increment();
    } else {
      metrics_.queue_wait_seconds->Observe(absl::ToDoubleSeconds(now - it->enqueued));
      batch->push_back(std::move(*it));
    }
    ++taken_or_dropped;
    it = queue_.erase(it);
  }
  auto count = queued_by_settings_.find(key);
  if (count != queued_by_settings_.end()) {
    count->second -= taken_or_dropped;
    if (count->second <= 0) queued_by_settings_.erase(count);
  }
  UpdateQueueDepth();
  return true;
}

void Batcher::RunBatch(const std::vector<Pending>& batch) {
  if (batch.empty()) return;
  std::vector<const Image*> images;
  images.reserve(batch.size());
  for (const Pending& p : batch) images.push_back(&p.request->jobs[p.index].image);
  const CaptionSettings& settings = batch.front().request->settings;

  const absl::Time start = absl::Now();
  absl::StatusOr<std::vector<std::string>> result;
  // An exception escaping the worker would end the process (libtorch reports errors this way).
  try {
    result = captioner_->Caption(images, settings);
  } catch (const std::exception& e) {
    result = absl::InternalError(absl::StrCat("captioner threw: ", e.what()));
  } catch (...) {
    result = absl::InternalError("captioner threw a non-standard exception");
  }
  if (result.ok() && result->size() != images.size()) {
    result = absl::InternalError(absl::StrCat("captioner returned ", result->size(),
                                              " captions for ", images.size(), " images"));
  }
  metrics_.batches->Increment();
  metrics_.batch_size->Observe(static_cast<double>(batch.size()));
  metrics_.batch_seconds->Observe(absl::ToDoubleSeconds(absl::Now() - start));

  absl::Status failure;
  if (result.ok()) {
    if (cache_ != nullptr) {
      for (size_t k = 0; k < batch.size(); ++k) {
        const std::string& key = batch[k].request->jobs[batch[k].index].cache_key;
        if (!key.empty()) cache_->Put(key, (*result)[k]);
      }
      metrics_.cache_entries->Set(static_cast<double>(cache_->size()));
    }
  } else {
    metrics_.batch_failures->Increment();
    const absl::Status& s = result.status();
    failure = absl::Status(s.code(), absl::StrCat("captioner failed on a batch of ", batch.size(),
                                                  " images: ", s.message()));
  }

  absl::MutexLock lock(&mu_);
  for (size_t k = 0; k < batch.size(); ++k) {
    Request& r = *batch[k].request;
    if (r.finished) continue;
    if (!failure.ok()) {
      // The whole call fails; its other images need not run.
      r.status = failure;
      r.finished = true;
      RemoveQueued(&r);
      r.done_cv.SignalAll();
      continue;
    }
    r.captions[batch[k].index] = std::move((*result)[k]);
    if (--r.remaining == 0) {
      r.finished = true;
      r.done_cv.SignalAll();
    }
  }
}

// ---------------------------------------------------------------------------------------------
// CaptionService

CaptionService::CaptionService(const CaptionServerOptions& options,
                               std::shared_ptr<Captioner> captioner, CaptionMetrics metrics)
    : options_(options),
      captioner_(std::move(captioner)),
      model_id_(captioner_->model_id()),
      metrics_(metrics),
      cache_(options.cache_capacity),
      batcher_(BatcherOptions{options.max_batch, options.max_wait, options.max_queued_images},
               captioner_, metrics, &cache_) {}

CaptionService::~CaptionService() = default;

void CaptionService::StartDraining() { draining_.store(true); }

void CaptionService::StopBatcher() { batcher_.Stop(); }

grpc::Status CaptionService::Caption(grpc::ServerContext* context,
                                     const v1::CaptionRequest* request,
                                     v1::CaptionResponse* response) {
  const absl::Time start = absl::Now();
  absl::Status status;
  // gRPC's sync server does not catch exceptions; one escaping would end the process.
  try {
    status = DoCaption(*context, *request, *response);
  } catch (const std::exception& e) {
    status = absl::InternalError(absl::StrCat("Caption failed: ", e.what()));
  }
  if (!status.ok()) response->Clear();
  const std::string code = absl::StatusCodeToString(status.code());
  metrics_.requests->WithLabels({code})->Increment();
  if (status.ok()) metrics_.latency_seconds->Observe(absl::ToDoubleSeconds(absl::Now() - start));
  return ToGrpcStatus(status);
}

grpc::Status CaptionService::Health(grpc::ServerContext* context, const v1::HealthRequest*,
                                    v1::HealthResponse* response) {
  if (absl::Status s = CheckBearerToken(*context, options_.auth_token); !s.ok()) {
    return ToGrpcStatus(s);
  }
  response->set_serving(!draining_.load());
  response->set_model_id(model_id_);
  response->set_queued_images(batcher_.queued_images());
  response->set_max_queued_images(options_.max_queued_images);
  response->set_max_batch(options_.max_batch);
  response->set_max_images_per_request(options_.max_images_per_request);
  return grpc::Status::OK;
}

absl::StatusOr<CaptionSettings> CaptionService::ParseSettings(
    const v1::CaptionRequest& request) const {
  CaptionSettings s;
  const std::string& task = request.task();
  if (task.empty()) {
    return absl::InvalidArgumentError("task is empty (e.g. \"<DETAILED_CAPTION>\")");
  }
  if (task.size() > kMaxTaskBytes) {
    return absl::InvalidArgumentError(
        absl::StrCat("task is ", task.size(), " bytes (max ", kMaxTaskBytes, ")"));
  }
  if (!captioner_->SupportsTask(task)) {
    return absl::InvalidArgumentError(absl::StrCat("task \"", absl::CHexEscape(task),
                                                   "\" is not supported by model ", model_id_));
  }
  s.task = task;
  if (!request.has_generation()) {
    return absl::InvalidArgumentError(
        "generation is missing (max_new_tokens, num_beams, repetition_penalty, "
        "no_repeat_ngram_size must all be set)");
  }
  const v1::GenerationOptions& g = request.generation();
  VIPER_RETURN_IF_ERROR(
      CheckRange(g.max_new_tokens(), 1, options_.max_new_tokens, "generation.max_new_tokens"));
  VIPER_RETURN_IF_ERROR(
      CheckRange(g.num_beams(), 1, options_.max_num_beams, "generation.num_beams"));
  const double penalty = g.repetition_penalty();
  if (!IsFinitePositive(penalty) || penalty > 10) {
    return absl::InvalidArgumentError(
        absl::StrCat("generation.repetition_penalty must be in (0, 10], got ", penalty));
  }
  VIPER_RETURN_IF_ERROR(CheckRange(g.no_repeat_ngram_size(), 0, g.max_new_tokens(),
                                   "generation.no_repeat_ngram_size"));
  s.max_new_tokens = g.max_new_tokens();
  s.num_beams = g.num_beams();
  s.repetition_penalty = penalty;
  s.no_repeat_ngram_size = g.no_repeat_ngram_size();
  return s;
}

absl::Status CaptionService::DoCaption(const grpc::ServerContext& context,
                                       const v1::CaptionRequest& request,
                                       v1::CaptionResponse& response) {
  // Authentication first, so an unauthenticated caller learns nothing from validation messages.
  VIPER_RETURN_IF_ERROR(CheckBearerToken(context, options_.auth_token));
  if (draining_.load()) return absl::UnavailableError("the captioner service is shutting down");
  if (request.protocol_version() != kCaptionProtocolVersion) {
    return absl::InvalidArgumentError(absl::StrCat("protocol_version ", request.protocol_version(),
                                                   " is not supported (this server speaks ",
                                                   kCaptionProtocolVersion, ")"));
  }
  const int n = request.images_size();
  if (n == 0) return absl::InvalidArgumentError("images is empty");
  if (n > options_.max_images_per_request) {
    return absl::InvalidArgumentError(
        absl::StrCat("images has ", n, " entries (max ", options_.max_images_per_request, ")"));
  }
  VIPER_ASSIGN_OR_RETURN(const CaptionSettings settings, ParseSettings(request));

  std::vector<Image> images;
  images.reserve(n);
  for (int i = 0; i < n; ++i) {
    VIPER_ASSIGN_OR_RETURN(Image image, DecodeImage(request.images(i), options_.image_limits,
                                                    absl::StrCat("images[", i, "]")));
    images.push_back(std::move(image));
  }
  metrics_.images->Increment(n);

  // Cached images skip the queue; the rest go as one group so they are answered together.
  std::vector<std::string> texts(n);
  std::vector<bool> cached(n, false);
  std::vector<std::string> keys(n);
  std::vector<int> job_index;
  for (int i = 0; i < n; ++i) {
    if (cache_.capacity() > 0) {
      keys[i] = CaptionCacheKey(images[i], settings, model_id_);
      if (std::optional<std::string> hit = cache_.Get(keys[i])) {
        texts[i] = *std::move(hit);
        cached[i] = true;
        metrics_.cache_hits->Increment();
        continue;
      }
      metrics_.cache_misses->Increment();
    }
    job_index.push_back(i);
  }
  // A queue already too full to take the misses refuses now, before they are prepared (a resize
  // each); the batcher still makes the binding check, since the queue can fill meanwhile.
  const int misses = static_cast<int>(job_index.size());
  if (misses > 0) {
    const int queued = batcher_.queued_images(), capacity = batcher_.options().max_queued_images;
    if (queued + misses > capacity) return QueueFullError(queued, capacity, misses);
  }
  std::vector<CaptionJob> jobs;
  jobs.reserve(misses);
  for (int i : job_index) {
    // Keyed by the image as sent; prepared here, on this request's thread, not in the batch.
    jobs.push_back(CaptionJob{captioner_->PrepareForBatch(std::move(images[i])), std::move(keys[i])});
  }
  if (!jobs.empty()) {
    VIPER_ASSIGN_OR_RETURN(std::vector<std::string> captioned,
                           batcher_.Caption(std::move(jobs), settings, DeadlineOf(context),
                                            [&context] { return context.IsCancelled(); }));
    for (size_t k = 0; k < captioned.size(); ++k) texts[job_index[k]] = std::move(captioned[k]);
  }
  response.mutable_captions()->Reserve(n);
  for (int i = 0; i < n; ++i) {
    v1::Caption* c = response.add_captions();
    c->set_text(std::move(texts[i]));
    c->set_cached(cached[i]);
  }
  response.set_model_id(model_id_);
  return absl::OkStatus();
}

// ---------------------------------------------------------------------------------------------
// CaptionServer

absl::StatusOr<std::unique_ptr<CaptionServer>> CaptionServer::Start(
    const CaptionServerOptions& options, std::shared_ptr<Captioner> captioner) {
  VIPER_RETURN_IF_ERROR(options.Validate());
  if (captioner == nullptr)
    return absl::InvalidArgumentError("StartCaptionServer: captioner is null");
  std::unique_ptr<CaptionServer> server(new CaptionServer());
  server->options_ = options;
  if (options.metrics_registry != nullptr) {
    server->registry_ = options.metrics_registry;
  } else {
    server->owned_registry_ = std::make_unique<MetricsRegistry>();
    server->registry_ = server->owned_registry_.get();
  }
  VIPER_ASSIGN_OR_RETURN(const CaptionMetrics metrics,
                         CaptionMetrics::Register(*server->registry_));
  server->service_ = std::make_unique<CaptionService>(options, std::move(captioner), metrics);

  GrpcServerSetup setup;
  setup.name = "captioner";
  setup.address = options.address;
  setup.tls = options.tls;
  setup.services = {server->service_.get()};
  setup.max_receive_message_bytes = options.max_receive_message_bytes;
  setup.max_send_message_bytes = options.max_send_message_bytes;
  setup.max_threads = options.max_threads;
  setup.quota_name = "viper-captioner";
  // Clients ping every 10 s to find connections a partition left dead (CreateCaptionChannel).
  setup.int_channel_args = {{GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_WITHOUT_DATA_MS, 5000},
                            {GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1}};
  VIPER_ASSIGN_OR_RETURN(StartedGrpcServer started, StartGrpcServer(setup));
  server->server_ = std::move(started.server);
  server->port_ = started.port;
  if (!options.metrics_address.empty()) {
    absl::StatusOr<std::unique_ptr<MetricsHttpServer>> http =
        MetricsHttpServer::Start(server->registry_, options.metrics_address);
    if (!http.ok()) return http.status();  // ~CaptionServer shuts the gRPC side down
    server->metrics_http_ = *std::move(http);
    server->metrics_port_ = server->metrics_http_->port();
  }
  return server;
}

CaptionServer::~CaptionServer() { Shutdown(); }

void CaptionServer::Shutdown() {
  absl::MutexLock lock(&shutdown_mu_);
  if (shut_down_) return;
  shut_down_ = true;
  if (service_ != nullptr) service_->StartDraining();
  if (server_ != nullptr) {
    // The worker keeps running meanwhile, so queued calls can finish within the grace period.
    server_->Shutdown(absl::ToChronoTime(absl::Now() + options_.shutdown_grace));
    server_->Wait();
  }
  if (service_ != nullptr) service_->StopBatcher();
  metrics_http_.reset();
}

absl::StatusOr<std::unique_ptr<CaptionServer>> StartCaptionServer(
    const CaptionServerOptions& options, std::shared_ptr<Captioner> captioner) {
  return CaptionServer::Start(options, std::move(captioner));
}

}  // namespace viper::captioner_service
