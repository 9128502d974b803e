// Splitting a WeightSet into WeightsChunk messages and putting it back together. A LoRA version of
// a 7B model is tens of MiB, far over a sane gRPC message limit, so every tensor travels in pieces
// of at most kMaxWeightsChunkBytes.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "protocol/episode.h"
#include "proto/learner.pb.h"

namespace viper::protocol {

namespace v1 = ::viper::learner::v1;

inline constexpr size_t kMaxWeightsChunkBytes = 1 << 20;
// A receiver refuses bigger sets: more than any LoRA + value head this project trains.
inline constexpr uint64_t kMaxWeightSetBytes = uint64_t{4} << 30;
inline constexpr size_t kMaxWeightTensors = 100000;

// Calls `emit` for each chunk of `set` in order (at least one chunk, the last with version_last);
// stops early and returns false as soon as `emit` does. `chunk_bytes` must be 1..1 MiB.
bool ForEachWeightsChunk(const WeightSet& set, size_t chunk_bytes,
                         const std::function<bool(const v1::WeightsChunk&)>& emit);

// All chunks at once (tests, small sets).
std::vector<v1::WeightsChunk> SplitWeightSet(const WeightSet& set,
                                             size_t chunk_bytes = kMaxWeightsChunkBytes);

// Checks that a set can be sent: unique non-empty names, dtype one of F32/BF16/F16/F64/I64/I32/U8,
// non-negative shape whose element count times the dtype size equals the byte count.
absl::Status ValidateWeightSet(const WeightSet& set);

// Rebuilds WeightSets from a chunk stream. Any chunk out of order (wrong version, offset, tensor
// index, name change mid-tensor, sizes that disagree) is DATA_LOSS naming what differs; the
// assembler then starts over with the next chunk that begins a version.
class WeightSetAssembler {
 public:
  // A completed set when `chunk` ends a version, nullopt while one is still in progress.
  absl::StatusOr<std::optional<WeightSet>> Add(v1::WeightsChunk&& chunk);
  // Drops a partly received version (the stream broke).
  void Reset();
  bool in_progress() const { return in_progress_; }

 private:
  absl::Status Fail(std::string message);

  bool in_progress_ = false;
  WeightSet set_;
  uint32_t num_tensors_ = 0;
  uint64_t total_bytes_ = 0;
  bool tensor_open_ = false;  // set_.tensors.back() is still receiving bytes
  uint64_t tensor_bytes_ = 0;
};

}  // namespace viper::protocol
