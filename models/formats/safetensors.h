// Reading and writing Hugging Face safetensors files, single or sharded.
//
// Format: an 8-byte little-endian header length N, N bytes of JSON (possibly space padded), then
// one contiguous little-endian row-major data buffer. Each header entry is `name: {"dtype",
// "shape", "data_offsets": [begin, end)}` relative to the buffer; the optional
// `__metadata__` entry maps strings to strings.
//
// Tensors are returned as at::Tensor (torch::Tensor is the same type; this header avoids the heavy
// <torch/torch.h>).
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/core/ScalarType.h>

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/types/span.h"

namespace viper::models {

// One header entry.
struct TensorInfo {
  std::string dtype;           // safetensors spelling: "F32", "BF16", "U16", ...
  std::vector<int64_t> shape;  // [] is a scalar
  uint64_t data_begin = 0;     // offsets into the data buffer, [begin, end)
  uint64_t data_end = 0;
  // The raw little-endian bytes inside the mapping; valid while the file object lives.
  absl::Span<const uint8_t> bytes;
};

// A read-only memory mapping of one safetensors file whose header has been fully validated:
// known dtypes, non-negative shapes, begin <= end, end within the buffer, size == numel × element
// size, no overlaps and (as the reference implementation requires) no holes or trailing bytes.
// Files holding FP8 (F8_*) or other dtypes this runtime cannot represent fail with Unimplemented.
//
// Thread-safe after Open: all methods are const. The file must not be truncated in place while
// open (touching mapped pages past the new end raises SIGBUS); replacing it by rename, as
// WriteSafetensors does, is safe.
class SafetensorsFile : public std::enable_shared_from_this<SafetensorsFile> {
 public:
  static absl::StatusOr<std::shared_ptr<SafetensorsFile>> Open(const std::string& path);

  ~SafetensorsFile();
  SafetensorsFile(const SafetensorsFile&) = delete;
  SafetensorsFile& operator=(const SafetensorsFile&) = delete;

  const std::string& path() const { return path_; }
  std::vector<std::string> names() const;  // sorted
  bool Has(absl::string_view name) const;
  size_t size() const { return tensors_.size(); }
  absl::StatusOr<TensorInfo> Info(absl::string_view name) const;
  const std::map<std::string, std::string>& metadata() const { return metadata_; }

  // Returns the tensor on the CPU.
  //
  // Zero-copy when the dtype maps to a torch dtype and the data is aligned to its element size
  // (always true for files from the Python writer): the tensor is a view over the mapping and holds
  // a reference to this object, so it stays valid after the caller drops its own pointer. The
  // mapping is read-only: writing into such a tensor in place faults. Call GetCopy (or .clone())
  // for a tensor you intend to modify.
  //
  // Otherwise an owned copy: misaligned data is copied as is; U16 → int32 and U32 → int64 are
  // widened exactly (torch 1.13 has no unsigned 16/32/64-bit types); U64 → int64 only when every
  // value fits, else OutOfRange. BOOL bytes other than 0/1 are rejected.
  absl::StatusOr<at::Tensor> Get(absl::string_view name) const;
  // Like Get, but always an owned, writable tensor.
  absl::StatusOr<at::Tensor> GetCopy(absl::string_view name) const;

  // The whole mapping (for tests and diagnostics).
  const uint8_t* mapping_data() const { return map_; }
  size_t mapping_size() const { return map_size_; }

 private:
  explicit SafetensorsFile(std::string path) : path_(std::move(path)) {}
  // Parse maps the file, then validates the header and fills tensors_ and metadata_ in steps.
  absl::Status Parse();
  absl::Status MapFile();  // sets map_ and map_size_
  // Checks the 8-byte header length, sets data_ and data_size_, returns the JSON header text.
  absl::StatusOr<absl::string_view> LocateHeader();
  // No overlaps, holes or trailing bytes between the tensors in tensors_.
  absl::Status CheckTensorsTileBuffer() const;
  absl::StatusOr<at::Tensor> GetImpl(absl::string_view name, bool allow_view) const;

  std::string path_;
  const uint8_t* map_ = nullptr;
  size_t map_size_ = 0;
  const uint8_t* data_ = nullptr;  // start of the data buffer inside the mapping
  uint64_t data_size_ = 0;
  std::map<std::string, TensorInfo, std::less<>> tensors_;
  std::map<std::string, std::string> metadata_;
};

// safetensors dtype name for a torch dtype ("F32", ...); InvalidArgument for dtypes the format
// cannot hold (complex, quantized).
absl::StatusOr<std::string> SafetensorsDtypeName(c10::ScalarType type);

// Writes tensors (any device or layout; copied to contiguous CPU one at a time) in the layout the
// Python writer produces: entries sorted by descending dtype alignment then name, `__metadata__`
// first, compact JSON padded with spaces to a multiple of 8 bytes. The file appears atomically:
// written to path + ".tmp", fsync'ed, then renamed over path. Names must be unique, valid UTF-8
// and not "__metadata__". Files meant for transformers/PEFT should carry {"format": "pt"}.
absl::Status WriteSafetensors(const std::string& path,
                              const std::vector<std::pair<std::string, at::Tensor>>& tensors,
                              const std::map<std::string, std::string>& metadata = {});

// The tensors of one checkpoint: a single safetensors file or a sharded set behind
// `model.safetensors.index.json`. Cheap to copy (files are shared).
class CheckpointTensors {
 public:
  // `dir/model.safetensors` if present, else `dir/model.safetensors.index.json`, whose every shard
  // must open and hold the tensors the index assigns to it.
  static absl::StatusOr<CheckpointTensors> OpenFolder(const std::string& dir);
  // One safetensors file, e.g. `adapter_model.safetensors`.
  static absl::StatusOr<CheckpointTensors> OpenFile(const std::string& path);

  const std::string& source() const { return source_; }
  bool Has(absl::string_view name) const;
  std::vector<std::string> names() const;  // sorted
  size_t size() const { return files_by_name_.size(); }
  // Which file holds `name` (for messages); empty when absent.
  std::string FileOf(absl::string_view name) const;

  absl::StatusOr<at::Tensor> Get(absl::string_view name) const;
  absl::StatusOr<TensorInfo> Info(absl::string_view name) const;
  // Get plus checks: shape must equal expected_shape (-1 matches any size), error
  // "tensor X in FILE has shape [a,b], expected [c,d]"; the result is converted to target_dtype
  // (floating to floating, integer to integer; other conversions are rejected). When no conversion
  // is needed the result may be a read-only view (see SafetensorsFile::Get).
  absl::StatusOr<at::Tensor> GetChecked(absl::string_view name,
                                        const std::vector<int64_t>& expected_shape,
                                        c10::ScalarType target_dtype) const;

 private:
  absl::StatusOr<std::shared_ptr<SafetensorsFile>> FileFor(absl::string_view name) const;

  std::string source_;
  std::map<std::string, std::shared_ptr<SafetensorsFile>, std::less<>> files_by_name_;
};

// Writes `dir/model-0000i-of-0000N.safetensors` (tensors kept in the given order, a new shard
// started when the next tensor would push the current one past max_shard_bytes; a larger tensor
// gets a shard of its own) and `dir/model.safetensors.index.json` with total_size and the
// weight_map. Always the sharded layout, even for one shard. Creates dir if needed.
absl::Status WriteShardedSafetensors(const std::string& dir,
                                     const std::vector<std::pair<std::string, at::Tensor>>& tensors,
                                     uint64_t max_shard_bytes,
                                     const std::map<std::string, std::string>& metadata = {
                                         {"format", "pt"}});

}  // namespace viper::models
