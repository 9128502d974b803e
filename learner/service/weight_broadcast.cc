#include "learner/service/weight_broadcast.h"

#include <utility>

#include "grpcpp/impl/codegen/proto_utils.h"
#include "protocol/weight_chunks.h"

namespace viper::learner {

// One WatchWeights stream. Its state moves under mu_: idle (have_ is current) -> writing a
// version chunk by chunk -> idle ... -> finished. gRPC calls OnWriteDone, OnCancel and OnDone on
// its own threads; the notifier calls Offer.
class WeightBroadcaster::Stream : public grpc::ServerWriteReactor<grpc::ByteBuffer> {
 public:
  Stream(WeightBroadcaster* owner, int64_t have, std::function<void()> on_done)
      : owner_(owner), have_(have), on_done_(std::move(on_done)) {}

  // Starts sending the newest version if it is above have_ and nothing is being sent.
  void Offer() ABSL_LOCKS_EXCLUDED(mu_) {
    std::shared_ptr<const SerializedVersion> current = owner_->Current();
    absl::MutexLock lock(&mu_);
    if (finished_ || sending_ != nullptr || current == nullptr || current->version <= have_) return;
    sending_ = std::move(current);
    next_chunk_ = 0;
    WriteNextLocked();
  }

  // Ends the stream with `status` unless it already ended.
  void End(const grpc::Status& status) ABSL_LOCKS_EXCLUDED(mu_) {
    absl::MutexLock lock(&mu_);
    FinishLocked(status);
  }

  void OnWriteDone(bool ok) override {
    bool offer = false;
    {
      absl::MutexLock lock(&mu_);
      if (!ok) {
        FinishLocked(grpc::Status::CANCELLED);  // the client went away mid-version
        return;
      }
      if (next_chunk_ < sending_->chunks.size()) {
        WriteNextLocked();
        return;
      }
      have_ = sending_->version;
      sending_ = nullptr;
      offer = !finished_;
    }
    if (offer) Offer();  // a version published while this one was on the wire
  }

  void OnCancel() override { End(grpc::Status::CANCELLED); }

  void OnDone() override {
    owner_->Remove(this);
    if (on_done_) on_done_();
    delete this;
  }

 private:
  void WriteNextLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    // The buffer is shared: gRPC takes references to its slices, it does not copy them.
    StartWrite(&sending_->chunks[next_chunk_++]);
  }
  void FinishLocked(const grpc::Status& status) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (finished_) return;
    finished_ = true;
    Finish(status);
  }

  WeightBroadcaster* const owner_;
  absl::Mutex mu_;
  int64_t have_ ABSL_GUARDED_BY(mu_);
  std::shared_ptr<const SerializedVersion> sending_ ABSL_GUARDED_BY(mu_);
  size_t next_chunk_ ABSL_GUARDED_BY(mu_) = 0;
  bool finished_ ABSL_GUARDED_BY(mu_) = false;
  const std::function<void()> on_done_;
};

WeightBroadcaster::WeightBroadcaster(WeightPublisher* publisher, size_t chunk_bytes)
    : publisher_(publisher), chunk_bytes_(chunk_bytes), notifier_([this] { NotifyLoop(); }) {}

WeightBroadcaster::~WeightBroadcaster() {
  Stop();
  quit_.store(true);
  notifier_.join();
}

std::shared_ptr<const SerializedVersion> WeightBroadcaster::Current() {
  std::shared_ptr<const protocol::WeightSet> set = publisher_->Current();
  if (set == nullptr) return nullptr;
  absl::MutexLock lock(&cache_mu_);
  if (cached_ != nullptr && cached_->version == set->version) return cached_;
  auto serialized = std::make_shared<SerializedVersion>();
  serialized->version = set->version;
  protocol::ForEachWeightsChunk(*set, chunk_bytes_, [&](const protocol::v1::WeightsChunk& chunk) {
    grpc::ByteBuffer buffer;
    bool own = false;
    (void)grpc::SerializationTraits<protocol::v1::WeightsChunk>::Serialize(chunk, &buffer, &own);
    serialized->bytes += buffer.Length();
    serialized->chunks.push_back(std::move(buffer));
    return true;
  });
  cached_ = std::move(serialized);
  return cached_;
}

grpc::ServerWriteReactor<grpc::ByteBuffer>* WeightBroadcaster::Open(grpc::CallbackServerContext* /*context*/,
                                                                    int64_t have_version,
                                                                    std::function<void()> on_done) {
  auto* stream = new Stream(this, have_version, std::move(on_done));
  bool stopped;
  {
    absl::MutexLock lock(&mu_);
    stopped = stopped_;
    if (!stopped) streams_.insert(stream);
  }
  if (stopped) {
    stream->End(grpc::Status::OK);
  } else {
    stream->Offer();  // a late joiner gets the current version at once
  }
  return stream;
}

void WeightBroadcaster::Remove(Stream* stream) {
  absl::MutexLock lock(&mu_);
  streams_.erase(stream);
}

void WeightBroadcaster::Stop() {
  absl::MutexLock lock(&mu_);
  stopped_ = true;
  // End takes only the stream's own lock, and OnDone (which takes mu_) runs later on a gRPC
  // thread, so no stream goes away while this loop holds mu_.
  for (Stream* s : streams_) s->End(grpc::Status::OK);
}

void WeightBroadcaster::NotifyLoop() {
  int64_t seen = -1;
  while (!quit_.load()) {
    std::shared_ptr<const protocol::WeightSet> set =
        publisher_->WaitNewer(seen, absl::Now() + absl::Milliseconds(200), [this] { return quit_.load(); });
    if (set == nullptr) continue;
    seen = set->version;
    (void)Current();  // serialize once, here, rather than in the first stream's Offer
    absl::MutexLock lock(&mu_);
    for (Stream* s : streams_) s->Offer();
  }
}

}  // namespace viper::learner
