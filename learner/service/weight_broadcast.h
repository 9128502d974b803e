// The WatchWeights fan-out. A version is serialized into WeightsChunk messages once, when the
// first stream needs it, and every stream sends the same reference-counted buffers: the learner's
// cost per extra watcher is the socket write, not a copy and a protobuf serialization of tens of
// MiB. Streams are gRPC callback reactors, so a watcher waiting for the next version holds no
// thread; one notifier thread follows the WeightPublisher and wakes the idle streams.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_set.h"
#include "absl/synchronization/mutex.h"
#include "grpcpp/server_context.h"
#include "grpcpp/support/byte_buffer.h"
#include "grpcpp/support/server_callback.h"
#include "learner/service/weight_publisher.h"

namespace viper::learner {

// One version as the wire carries it.
struct SerializedVersion {
  int64_t version = 0;
  std::vector<grpc::ByteBuffer> chunks;  // WeightsChunk messages, in order
  uint64_t bytes = 0;
};

class WeightBroadcaster {
 public:
  // `publisher` must outlive this; chunks carry at most `chunk_bytes` of tensor data.
  WeightBroadcaster(WeightPublisher* publisher, size_t chunk_bytes);
  ~WeightBroadcaster();  // ends every stream (OK) and the notifier
  WeightBroadcaster(const WeightBroadcaster&) = delete;
  WeightBroadcaster& operator=(const WeightBroadcaster&) = delete;

  // A stream that sends each version above `have_version` as it is published; it ends CANCELLED
  // when the client goes, OK when the broadcaster ends or stops. `on_done` runs when gRPC is
  // finished with the stream (for the service's watcher count).
  grpc::ServerWriteReactor<grpc::ByteBuffer>* Open(grpc::CallbackServerContext* context,
                                                   int64_t have_version, std::function<void()> on_done);

  // Ends every open stream with OK, and streams opened later at once (the learner is draining).
  void Stop();

  // The current version serialized (cached: built once per version). Null before the first Publish.
  std::shared_ptr<const SerializedVersion> Current();

 private:
  class Stream;
  void NotifyLoop();
  void Remove(Stream* stream);

  WeightPublisher* const publisher_;
  const size_t chunk_bytes_;
  absl::Mutex mu_;
  absl::flat_hash_set<Stream*> streams_ ABSL_GUARDED_BY(mu_);
  bool stopped_ ABSL_GUARDED_BY(mu_) = false;
  absl::Mutex cache_mu_;  // held while serializing, so a version is serialized once
  std::shared_ptr<const SerializedVersion> cached_ ABSL_GUARDED_BY(cache_mu_);
  std::atomic<bool> quit_{false};
  std::thread notifier_;
};

}  // namespace viper::learner
