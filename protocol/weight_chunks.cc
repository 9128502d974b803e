#include "protocol/weight_chunks.h"

#include <algorithm>
#include <string>
#include <utility>

#include "absl/container/flat_hash_set.h"
#include "absl/strings/str_cat.h"

namespace viper::protocol {
namespace {

// Bytes per element of the safetensors dtypes a weight set may hold; 0 for unknown.
size_t DtypeSize(absl::string_view dtype) {
  if (dtype == "F32" || dtype == "I32") return 4;
  if (dtype == "BF16" || dtype == "F16") return 2;
  if (dtype == "F64" || dtype == "I64") return 8;
  if (dtype == "U8") return 1;
  return 0;
}

}  // namespace

bool ForEachWeightsChunk(const WeightSet& set, size_t chunk_bytes,
                         const std::function<bool(const v1::WeightsChunk&)>& emit) {
  chunk_bytes = std::clamp<size_t>(chunk_bytes, 1, kMaxWeightsChunkBytes);
  v1::WeightsChunk chunk;
  chunk.set_version(set.version);
  chunk.set_oldest_usable_version(set.oldest_usable_version);
  chunk.set_num_tensors(static_cast<uint32_t>(set.tensors.size()));
  if (set.tensors.empty()) {
    chunk.set_tensor_last(true);
    chunk.set_version_last(true);
    return emit(chunk);
  }
  for (size_t i = 0; i < set.tensors.size(); ++i) {
    const WeightTensor& t = set.tensors[i];
    chunk.set_tensor_index(static_cast<uint32_t>(i));
    chunk.set_name(t.name);
    chunk.set_dtype(t.dtype);
    chunk.mutable_shape()->Assign(t.shape.begin(), t.shape.end());
    chunk.set_tensor_bytes(t.bytes.size());
    size_t offset = 0;
    do {
      const size_t n = std::min(chunk_bytes, t.bytes.size() - offset);
      chunk.set_offset(offset);
      chunk.set_data(t.bytes.data() + offset, n);
      offset += n;
      chunk.set_tensor_last(offset == t.bytes.size());
      chunk.set_version_last(chunk.tensor_last() && i + 1 == set.tensors.size());
      if (!emit(chunk)) return false;
    } while (offset < t.bytes.size());
  }
  return true;
}

std::vector<v1::WeightsChunk> SplitWeightSet(const WeightSet& set, size_t chunk_bytes) {
  std::vector<v1::WeightsChunk> out;
  ForEachWeightsChunk(set, chunk_bytes, [&](const v1::WeightsChunk& c) {
    out.push_back(c);
    return true;
  });
  return out;
}

absl::Status ValidateWeightSet(const WeightSet& set) {
  if (set.tensors.size() > kMaxWeightTensors) {
    return absl::InvalidArgumentError(absl::StrCat("weight set has ", set.tensors.size(),
                                                   " tensors (max ", kMaxWeightTensors, ")"));
  }
  absl::flat_hash_set<absl::string_view> names;
  uint64_t total = 0;
  for (size_t i = 0; i < set.tensors.size(); ++i) {
    const WeightTensor& t = set.tensors[i];
    const std::string where = absl::StrCat("tensors[", i, "] (\"", t.name, "\")");
    if (t.name.empty()) return absl::InvalidArgumentError(absl::StrCat(where, " has no name"));
    if (!names.insert(t.name).second) {
      return absl::InvalidArgumentError(absl::StrCat(where, " repeats a name"));
    }
    const size_t elem = DtypeSize(t.dtype);
    if (elem == 0) {
      return absl::InvalidArgumentError(
          absl::StrCat(where, " has unknown dtype \"", t.dtype, "\""));
    }
    uint64_t count = 1;
    for (int64_t d : t.shape) {
      if (d < 0 || (d > 0 && count > kMaxWeightSetBytes / static_cast<uint64_t>(d))) {
        return absl::InvalidArgumentError(absl::StrCat(where, " has a bad shape dimension ", d));
      }
      count *= static_cast<uint64_t>(d);
    }
    if (count * elem != t.bytes.size()) {
      return absl::InvalidArgumentError(absl::StrCat(
          where, " has ", t.bytes.size(), " bytes, its shape and dtype need ", count * elem));
    }
    total += t.bytes.size();
    if (total > kMaxWeightSetBytes) {
      return absl::InvalidArgumentError(
          absl::StrCat("weight set exceeds ", kMaxWeightSetBytes, " bytes"));
    }
  }
  return absl::OkStatus();
}

void WeightSetAssembler::Reset() {
  in_progress_ = false;
  set_ = WeightSet();
  num_tensors_ = 0;
  total_bytes_ = 0;
  tensor_open_ = false;
  tensor_bytes_ = 0;
}

absl::Status WeightSetAssembler::Fail(std::string message) {
  Reset();
  return absl::DataLossError(absl::StrCat("weights stream: ", message));
}

absl::StatusOr<std::optional<WeightSet>> WeightSetAssembler::Add(v1::WeightsChunk&& c) {
  if (!in_progress_) {
    if (c.tensor_index() != 0 || c.offset() != 0) {
      return Fail(absl::StrCat("version ", c.version(), " starts at tensor ", c.tensor_index(),
                               " offset ", c.offset(), " (expected the first chunk)"));
    }
    if (c.num_tensors() > kMaxWeightTensors) {
      return Fail(
          absl::StrCat("version ", c.version(), " announces ", c.num_tensors(), " tensors"));
    }
    in_progress_ = true;
    set_.version = c.version();
    set_.oldest_usable_version = c.oldest_usable_version();
    num_tensors_ = c.num_tensors();
    if (num_tensors_ == 0) {
      if (!c.version_last()) return Fail("an empty version must be a single chunk");
      WeightSet done = std::move(set_);
      Reset();
      return std::optional<WeightSet>(std::move(done));
    }
  } else if (c.version() != set_.version || c.num_tensors() != num_tensors_) {
    return Fail(absl::StrCat("chunk of version ", c.version(), " (", c.num_tensors(),
                             " tensors) inside version ", set_.version, " (", num_tensors_,
                             " tensors)"));
  }

  if (!tensor_open_) {
    if (c.tensor_index() != set_.tensors.size() || c.offset() != 0) {
      return Fail(absl::StrCat("expected tensor ", set_.tensors.size(), " at offset 0, got tensor ",
                               c.tensor_index(), " offset ", c.offset()));
    }
    if (c.tensor_index() >= num_tensors_) {
      return Fail(
          absl::StrCat("tensor ", c.tensor_index(), " beyond the announced ", num_tensors_));
    }
    if (c.name().empty()) return Fail(absl::StrCat("tensor ", c.tensor_index(), " has no name"));
    if (c.tensor_bytes() > kMaxWeightSetBytes - total_bytes_) {
      return Fail(
          absl::StrCat("version ", set_.version, " exceeds ", kMaxWeightSetBytes, " bytes"));
    }
    WeightTensor& t = set_.tensors.emplace_back();
    t.name = std::move(*c.mutable_name());
    t.dtype = std::move(*c.mutable_dtype());
    t.shape.assign(c.shape().begin(), c.shape().end());
    t.bytes.reserve(c.tensor_bytes());
    tensor_bytes_ = c.tensor_bytes();
    total_bytes_ += tensor_bytes_;
    tensor_open_ = true;
  } else {
    const WeightTensor& t = set_.tensors.back();
    if (c.tensor_index() + 1 != set_.tensors.size() || c.name() != t.name ||
        c.offset() != t.bytes.size() || c.tensor_bytes() != tensor_bytes_) {
      return Fail(absl::StrCat("expected tensor ", set_.tensors.size() - 1, " (\"", t.name,
                               "\") at offset ", t.bytes.size(), ", got tensor ", c.tensor_index(),
                               " (\"", c.name(), "\") at offset ", c.offset()));
    }
  }
  WeightTensor& t = set_.tensors.back();
  if (c.data().size() > tensor_bytes_ - t.bytes.size()) {
    return Fail(
        absl::StrCat("tensor \"", t.name, "\" gets more than its ", tensor_bytes_, " bytes"));
  }
  t.bytes.append(c.data());
  if (c.tensor_last()) {
    if (t.bytes.size() != tensor_bytes_) {
      return Fail(absl::StrCat("tensor \"", t.name, "\" ended after ", t.bytes.size(), " of ",
                               tensor_bytes_, " bytes"));
    }
    tensor_open_ = false;
  }
  if (!c.version_last()) return std::optional<WeightSet>();
  if (tensor_open_ || set_.tensors.size() != num_tensors_) {
    return Fail(absl::StrCat("version ", set_.version, " ended after ", set_.tensors.size(), " of ",
                             num_tensors_, " tensors"));
  }
  WeightSet done = std::move(set_);
  Reset();
  return std::optional<WeightSet>(std::move(done));
}

}  // namespace viper::protocol
