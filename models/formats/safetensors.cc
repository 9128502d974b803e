#include "models/formats/safetensors.h"

#include <ATen/ops/empty.h>
#include <ATen/ops/from_blob.h>
#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <limits>
#include <new>
#include <nlohmann/json.hpp>
#include <set>

#include "absl/status/status.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "common/file_io.h"
#include "common/status_macros.h"

#if !defined(__BYTE_ORDER__) || __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
#error "safetensors data is little-endian; this reader maps it without byte swapping"
#endif

namespace viper::models {
namespace {

namespace fs = std::filesystem;
using Json = nlohmann::json;

// Same cap as the reference implementation; real headers are well under 1 MB.
constexpr uint64_t kMaxHeaderBytes = 100'000'000;
constexpr char kMetadataKey[] = "__metadata__";

enum class Load { kDirect, kWidenU16, kWidenU32, kWidenU64 };

struct DtypeSpec {
  const char* name;
  int size;
  // Position in the reference Dtype enum (ascending alignment); the writer sorts by it.
  int rank;
  Load load;
  c10::ScalarType torch_type;  // the type Get returns
};

constexpr DtypeSpec kDtypes[] = {
    {"BOOL", 1, 0, Load::kDirect, c10::ScalarType::Bool},
    {"U8", 1, 1, Load::kDirect, c10::ScalarType::Byte},
    {"I8", 1, 2, Load::kDirect, c10::ScalarType::Char},
    {"I16", 2, 5, Load::kDirect, c10::ScalarType::Short},
    {"U16", 2, 6, Load::kWidenU16, c10::ScalarType::Int},
    {"F16", 2, 7, Load::kDirect, c10::ScalarType::Half},
    {"BF16", 2, 8, Load::kDirect, c10::ScalarType::BFloat16},
    {"I32", 4, 9, Load::kDirect, c10::ScalarType::Int},
    {"U32", 4, 10, Load::kWidenU32, c10::ScalarType::Long},
    {"F32", 4, 11, Load::kDirect, c10::ScalarType::Float},
    {"F64", 8, 12, Load::kDirect, c10::ScalarType::Double},
    {"I64", 8, 13, Load::kDirect, c10::ScalarType::Long},
    {"U64", 8, 14, Load::kWidenU64, c10::ScalarType::Long},
};

const DtypeSpec* FindDtype(absl::string_view name) {
  for (const DtypeSpec& spec : kDtypes) {
    if (name == spec.name) return &spec;
  }
  return nullptr;
}

const DtypeSpec* FindDtype(c10::ScalarType type) {
  for (const DtypeSpec& spec : kDtypes) {
    if (spec.load == Load::kDirect && spec.torch_type == type) return &spec;
  }
  return nullptr;
}

// Dtypes the format defines but this runtime cannot represent.
bool IsSpecDtypeWeCannotLoad(absl::string_view name) {
  return absl::StartsWith(name, "F8_") || absl::StartsWith(name, "F6_") || name == "F4" ||
         name == "C64";
}

std::string ErrnoText(int err) { return std::strerror(err); }

std::string ShapeString(absl::Span<const int64_t> shape) {
  return absl::StrCat("[", absl::StrJoin(shape, ","), "]");
}

// Overflow-checked product; false on overflow.
bool CheckedMul(uint64_t a, uint64_t b, uint64_t* out) {
  return !__builtin_mul_overflow(a, b, out);
}

// `what` names the field and the file.
absl::StatusOr<uint64_t> NonNegativeInt(const Json& value, absl::string_view what) {
  // The parser stores every non-negative integer literal as unsigned.
  if (!value.is_number_unsigned()) {
    return absl::InvalidArgumentError(
        absl::StrFormat("%s must be a non-negative integer, got %s", what, value.dump()));
  }
  return value.get<uint64_t>();
}

// A whole small file as a string (index files).
absl::StatusOr<std::string> ReadSmallFile(const std::string& path, uint64_t max_bytes) {
  int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    int err = errno;
    return absl::ErrnoToStatus(err, absl::StrCat("cannot open ", path));
  }
  std::string out;
  struct stat st;
  if (::fstat(fd, &st) == 0 && static_cast<uint64_t>(st.st_size) > max_bytes) {
    ::close(fd);
    return absl::InvalidArgumentError(
        absl::StrFormat("%s is %d bytes, more than the %d allowed", path, st.st_size, max_bytes));
  }
  char buf[1 << 16];
  while (true) {
    ssize_t n = ::read(fd, buf, sizeof(buf));
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) {
      int err = errno;
      ::close(fd);
      return absl::ErrnoToStatus(err, absl::StrCat("cannot read ", path));
    }
    if (n == 0) break;
    out.append(buf, static_cast<size_t>(n));
  }
  ::close(fd);
  return out;
}

template <typename Fn>
absl::StatusOr<at::Tensor> TorchCall(absl::string_view what, Fn&& fn) {
  try {
    return fn();
  } catch (const std::bad_alloc&) {
    return absl::ResourceExhaustedError(absl::StrCat("out of memory while ", what));
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("torch failed while ", what, ": ", e.what()));
  }
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// SafetensorsFile

absl::StatusOr<std::shared_ptr<SafetensorsFile>> SafetensorsFile::Open(const std::string& path) {
  std::shared_ptr<SafetensorsFile> file(new SafetensorsFile(path));
  VIPER_RETURN_IF_ERROR(file->Parse());
  return file;
}

SafetensorsFile::~SafetensorsFile() {
  if (map_ != nullptr) ::munmap(const_cast<uint8_t*>(map_), map_size_);
}

namespace {

// Parses the JSON header, refusing duplicate top-level keys: they would silently shadow each other
// in the parsed object.
absl::StatusOr<Json> ParseHeaderJson(absl::string_view text, const std::string& path) {
  std::string duplicate;
  std::set<std::string> seen;
  Json::parser_callback_t on_event = [&](int depth, Json::parse_event_t event, Json& parsed) {
    if (depth == 1 && event == Json::parse_event_t::key && duplicate.empty()) {
      std::string key = parsed.get<std::string>();
      if (!seen.insert(key).second) duplicate = std::move(key);
    }
    return true;
  };
  Json header;
  try {
    header = Json::parse(text.data(), text.data() + text.size(), on_event);
  } catch (const Json::exception& e) {
    return absl::InvalidArgumentError(
        absl::StrCat("header of ", path, " is not valid JSON: ", e.what()));
  }
  if (!header.is_object()) {
    return absl::InvalidArgumentError(
        absl::StrCat("header of ", path, " is not a JSON object (got ", header.type_name(), ")"));
  }
  if (!duplicate.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat("header of ", path, " lists ", duplicate, " more than once"));
  }
  return header;
}

// Adds the string-to-string `__metadata__` entry (null means none) to `metadata`.
absl::Status ReadMetadata(const Json& entry, const std::string& path,
                          std::map<std::string, std::string>* metadata) {
  if (entry.is_null()) return absl::OkStatus();
  if (!entry.is_object()) {
    return absl::InvalidArgumentError(
        absl::StrCat("__metadata__ in ", path, " must be an object, got ", entry.type_name()));
  }
  for (auto& [key, value] : entry.items()) {
    if (!value.is_string()) {
      return absl::InvalidArgumentError(absl::StrCat("__metadata__ key ", key, " in ", path,
                                                     " must map to a string, got ", value.dump()));
    }
    (*metadata)[key] = value.get<std::string>();
  }
  return absl::OkStatus();
}

// The fields of one tensor entry, present and of the right JSON type.
struct EntryFields {
  const Json* dtype;
  const Json* shape;
  const Json* offsets;
};

// `where` names the tensor and the file in messages.
absl::StatusOr<EntryFields> FindEntryFields(const Json& entry, const std::string& where) {
  if (!entry.is_object()) {
    return absl::InvalidArgumentError(
        absl::StrCat(where, ": entry must be an object, got ", entry.type_name()));
  }
  auto dtype_it = entry.find("dtype");
  auto shape_it = entry.find("shape");
  auto offsets_it = entry.find("data_offsets");
  if (dtype_it == entry.end() || !dtype_it->is_string()) {
    return absl::InvalidArgumentError(absl::StrCat(where, ": missing string field 'dtype'"));
  }
  if (shape_it == entry.end() || !shape_it->is_array()) {
    return absl::InvalidArgumentError(absl::StrCat(where, ": missing array field 'shape'"));
  }
  if (offsets_it == entry.end() || !offsets_it->is_array() || offsets_it->size() != 2) {
    return absl::InvalidArgumentError(
        absl::StrCat(where, ": 'data_offsets' must be an array [begin, end]"));
  }
  return EntryFields{&*dtype_it, &*shape_it, &*offsets_it};
}

// Unimplemented for dtypes the format defines but this runtime cannot hold, so the caller learns
// the file is valid but unsupported rather than corrupt.
absl::StatusOr<const DtypeSpec*> LookUpDtype(const std::string& dtype, const std::string& where) {
  const DtypeSpec* spec = FindDtype(dtype);
  if (spec != nullptr) return spec;
  if (IsSpecDtypeWeCannotLoad(dtype)) {
    return absl::UnimplementedError(absl::StrCat(
        where, " has dtype ", dtype,
        ", which this runtime does not support (FP8/FP6/FP4/complex checkpoints cannot be "
        "loaded; use a BF16/F16/F32 export)"));
  }
  return absl::InvalidArgumentError(absl::StrCat(where, ": unknown dtype '", dtype, "'"));
}

// Fills `dims` and returns the element count; every dimension must fit int64 (torch sizes).
absl::StatusOr<uint64_t> ParseShape(const Json& shape, const std::string& where,
                                    std::vector<int64_t>* dims) {
  uint64_t numel = 1;
  for (const Json& dim : shape) {
    VIPER_ASSIGN_OR_RETURN(uint64_t d, NonNegativeInt(dim, absl::StrCat(where, ": shape entry")));
    if (d > static_cast<uint64_t>(std::numeric_limits<int64_t>::max()) ||
        !CheckedMul(numel, d, &numel)) {
      return absl::InvalidArgumentError(
          absl::StrCat(where, ": shape overflows a 64-bit element count"));
    }
    dims->push_back(static_cast<int64_t>(d));
  }
  return numel;
}

// Sets info->data_begin/data_end after checking that they lie in the buffer and span exactly the
// `nbytes` that info->dtype and info->shape need.
absl::Status ParseOffsets(const Json& offsets, const std::string& where, uint64_t data_size,
                          uint64_t nbytes, TensorInfo* info) {
  VIPER_ASSIGN_OR_RETURN(info->data_begin,
                         NonNegativeInt(offsets[0], absl::StrCat(where, ": begin offset")));
  VIPER_ASSIGN_OR_RETURN(info->data_end,
                         NonNegativeInt(offsets[1], absl::StrCat(where, ": end offset")));
  if (info->data_begin > info->data_end) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "%s: data_offsets [%d, %d] begin after they end", where, info->data_begin, info->data_end));
  }
  if (info->data_end > data_size) {
    return absl::InvalidArgumentError(
        absl::StrFormat("%s: data_offsets [%d, %d] run past the end of the %d-byte data buffer",
                        where, info->data_begin, info->data_end, data_size));
  }
  if (info->data_end - info->data_begin != nbytes) {
    return absl::InvalidArgumentError(
        absl::StrFormat("%s: dtype %s shape %s needs %d bytes but data_offsets [%d, %d] span %d",
                        where, info->dtype, ShapeString(info->shape), nbytes, info->data_begin,
                        info->data_end, info->data_end - info->data_begin));
  }
  return absl::OkStatus();
}

// One validated tensor entry; `data` is the file's data buffer, which the offsets index.
absl::StatusOr<TensorInfo> ParseTensorEntry(const std::string& name, const Json& entry,
                                            const std::string& path,
                                            absl::Span<const uint8_t> data) {
  const std::string where = absl::StrCat("tensor ", name, " in ", path);
  VIPER_ASSIGN_OR_RETURN(EntryFields fields, FindEntryFields(entry, where));
  TensorInfo info;
  info.dtype = fields.dtype->get<std::string>();
  VIPER_ASSIGN_OR_RETURN(const DtypeSpec* spec, LookUpDtype(info.dtype, where));
  VIPER_ASSIGN_OR_RETURN(uint64_t numel, ParseShape(*fields.shape, where, &info.shape));
  uint64_t nbytes = 0;
  if (!CheckedMul(numel, spec->size, &nbytes)) {
    return absl::InvalidArgumentError(
        absl::StrCat(where, ": shape ", ShapeString(info.shape), " overflows a 64-bit byte count"));
  }
  VIPER_RETURN_IF_ERROR(ParseOffsets(*fields.offsets, where, data.size(), nbytes, &info));
  info.bytes = absl::MakeConstSpan(data.data() + info.data_begin, nbytes);
  return info;
}

}  // namespace

absl::Status SafetensorsFile::Parse() {
  VIPER_RETURN_IF_ERROR(MapFile());
  VIPER_ASSIGN_OR_RETURN(absl::string_view header_text, LocateHeader());
  VIPER_ASSIGN_OR_RETURN(Json header, ParseHeaderJson(header_text, path_));
  // Entries in the header's (sorted) key order, so the first bad one is the one reported.
  for (auto& [name, entry] : header.items()) {
    if (name == kMetadataKey) {
      VIPER_RETURN_IF_ERROR(ReadMetadata(entry, path_, &metadata_));
      continue;
    }
    VIPER_ASSIGN_OR_RETURN(
        TensorInfo info,
        ParseTensorEntry(name, entry, path_, absl::MakeConstSpan(data_, data_size_)));
    tensors_.emplace(name, std::move(info));
  }
  return CheckTensorsTileBuffer();
}

absl::Status SafetensorsFile::MapFile() {
  const std::string& path = path_;
  int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    int err = errno;
    return absl::ErrnoToStatus(err, absl::StrCat("cannot open safetensors file ", path));
  }
  struct stat st;
  if (::fstat(fd, &st) != 0) {
    int err = errno;
    ::close(fd);
    return absl::ErrnoToStatus(err, absl::StrCat("cannot stat ", path));
  }
  if (!S_ISREG(st.st_mode)) {
    ::close(fd);
    return absl::InvalidArgumentError(absl::StrCat(path, " is not a regular file"));
  }
  const uint64_t file_size = static_cast<uint64_t>(st.st_size);
  if (file_size < 8) {
    ::close(fd);
    return absl::InvalidArgumentError(absl::StrFormat(
        "%s is not a safetensors file: %d bytes, shorter than the 8-byte header length", path,
        file_size));
  }
  void* map = ::mmap(nullptr, file_size, PROT_READ, MAP_PRIVATE, fd, 0);
  int map_err = errno;
  ::close(fd);  // the mapping keeps the file referenced
  if (map == MAP_FAILED) {
    return absl::ErrnoToStatus(map_err, absl::StrCat("cannot mmap ", path));
  }
  map_ = static_cast<const uint8_t*>(map);
  map_size_ = file_size;
  return absl::OkStatus();
}

absl::StatusOr<absl::string_view> SafetensorsFile::LocateHeader() {
  const uint64_t file_size = map_size_;
  uint64_t header_len = 0;
  std::memcpy(&header_len, map_, 8);  // little-endian host (checked at compile time)
  if (header_len > kMaxHeaderBytes) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "header length %d in %s exceeds the %d-byte limit (corrupt or not a safetensors file)",
        header_len, path_, kMaxHeaderBytes));
  }
  if (header_len > file_size - 8) {
    return absl::InvalidArgumentError(
        absl::StrFormat("header length %d in %s runs past the end of the file (%d bytes)",
                        header_len, path_, file_size));
  }
  data_ = map_ + 8 + header_len;
  data_size_ = file_size - 8 - header_len;
  return absl::string_view(reinterpret_cast<const char*>(map_ + 8), header_len);
}

absl::Status SafetensorsFile::CheckTensorsTileBuffer() const {
  // The spec requires the tensors to tile the buffer exactly (no overlaps, holes or tail), which
  // rules out polyglot files hiding other content.
  std::vector<std::pair<const std::string*, const TensorInfo*>> by_offset;
  by_offset.reserve(tensors_.size());
  for (const auto& [name, info] : tensors_) by_offset.emplace_back(&name, &info);
  std::sort(by_offset.begin(), by_offset.end(), [](const auto& a, const auto& b) {
    return std::make_pair(a.second->data_begin, a.second->data_end) <
           std::make_pair(b.second->data_begin, b.second->data_end);
  });
  uint64_t covered = 0;
  const std::string* previous = nullptr;
  for (const auto& [name, info] : by_offset) {
    if (info->data_begin < covered) {
      return absl::InvalidArgumentError(absl::StrFormat(
          "tensors %s and %s in %s overlap (bytes [%d, %d) and [%d, %d))", *previous, *name, path_,
          tensors_.find(*previous)->second.data_begin, covered, info->data_begin, info->data_end));
    }
    if (info->data_begin > covered) {
      return absl::InvalidArgumentError(
          absl::StrFormat("%s leaves bytes [%d, %d) of its data buffer unused before tensor %s",
                          path_, covered, info->data_begin, *name));
    }
    covered = info->data_end;
    previous = name;
  }
  if (covered != data_size_) {
    const uint64_t header_len = map_size_ - 8 - data_size_;
    return absl::InvalidArgumentError(absl::StrFormat(
        "%s has %d bytes after the last tensor's data (the file is %d bytes; header and "
        "tensors account for %d)",
        path_, data_size_ - covered, map_size_, 8 + header_len + covered));
  }
  return absl::OkStatus();
}

std::vector<std::string> SafetensorsFile::names() const {
  std::vector<std::string> out;
  out.reserve(tensors_.size());
  for (const auto& [name, info] : tensors_) out.push_back(name);
  return out;
}

bool SafetensorsFile::Has(absl::string_view name) const {
  return tensors_.find(name) != tensors_.end();
}

absl::StatusOr<TensorInfo> SafetensorsFile::Info(absl::string_view name) const {
  auto it = tensors_.find(name);
  if (it == tensors_.end()) {
    return absl::NotFoundError(absl::StrCat("tensor ", name, " not found in ", path_));
  }
  return it->second;
}

absl::StatusOr<at::Tensor> SafetensorsFile::Get(absl::string_view name) const {
  return GetImpl(name, /*allow_view=*/true);
}

absl::StatusOr<at::Tensor> SafetensorsFile::GetCopy(absl::string_view name) const {
  return GetImpl(name, /*allow_view=*/false);
}

absl::StatusOr<at::Tensor> SafetensorsFile::GetImpl(absl::string_view name, bool allow_view) const {
  auto it = tensors_.find(name);
  if (it == tensors_.end()) {
    return absl::NotFoundError(absl::StrCat("tensor ", name, " not found in ", path_));
  }
  const TensorInfo& info = it->second;
  const DtypeSpec& spec = *FindDtype(info.dtype);  // validated in Parse
  const uint8_t* src = info.bytes.data();
  const size_t nbytes = info.bytes.size();
  const size_t numel = nbytes / spec.size;
  const std::string where = absl::StrCat("tensor ", name, " in ", path_);

  if (info.dtype == "BOOL") {
    // torch assumes bool bytes are exactly 0 or 1.
    for (size_t i = 0; i < nbytes; ++i) {
      if (src[i] > 1) {
        return absl::InvalidArgumentError(
            absl::StrFormat("%s: BOOL element %d has byte value %d (must be 0 or 1)", where, i,
                            static_cast<int>(src[i])));
      }
    }
  }
  if (spec.load == Load::kWidenU64) {
    for (size_t i = 0; i < numel; ++i) {
      uint64_t v;
      std::memcpy(&v, src + 8 * i, 8);
      if (v > static_cast<uint64_t>(std::numeric_limits<int64_t>::max())) {
        return absl::OutOfRangeError(absl::StrFormat(
            "%s: U64 element %d = %d does not fit the int64 tensor it is loaded as", where, i, v));
      }
    }
  }

  const auto options = at::TensorOptions().dtype(spec.torch_type);
  const bool aligned = reinterpret_cast<uintptr_t>(src) % spec.size == 0;
  if (spec.load == Load::kDirect && allow_view && aligned) {
    // The deleter owns a reference, so the mapping outlives every view of it.
    std::shared_ptr<const SafetensorsFile> self = shared_from_this();
    return TorchCall(absl::StrCat("wrapping ", where), [&]() {
      return at::from_blob(
          const_cast<uint8_t*>(src), info.shape, [self](void*) {}, options);
    });
  }
  return TorchCall(absl::StrCat("copying ", where), [&]() {
    at::Tensor out = at::empty(info.shape, options);
    switch (spec.load) {
      case Load::kDirect:
        if (nbytes > 0) std::memcpy(out.data_ptr(), src, nbytes);
        break;
      case Load::kWidenU16: {
        int32_t* dst = out.data_ptr<int32_t>();
        for (size_t i = 0; i < numel; ++i) {
          uint16_t v;
          std::memcpy(&v, src + 2 * i, 2);
          dst[i] = v;
        }
        break;
      }
      case Load::kWidenU32: {
        int64_t* dst = out.data_ptr<int64_t>();
        for (size_t i = 0; i < numel; ++i) {
          uint32_t v;
          std::memcpy(&v, src + 4 * i, 4);
          dst[i] = v;
        }
        break;
      }
      case Load::kWidenU64: {
        int64_t* dst = out.data_ptr<int64_t>();
        for (size_t i = 0; i < numel; ++i) {
          uint64_t v;
          std::memcpy(&v, src + 8 * i, 8);
          dst[i] = static_cast<int64_t>(v);  // range checked above
        }
        break;
      }
    }
    return out;
  });
}

// ---------------------------------------------------------------------------------------------
// Writing

absl::StatusOr<std::string> SafetensorsDtypeName(c10::ScalarType type) {
  const DtypeSpec* spec = FindDtype(type);
  if (spec == nullptr) {
    return absl::InvalidArgumentError(
        absl::StrCat("torch dtype ", c10::toString(type), " has no safetensors equivalent"));
  }
  return std::string(spec->name);
}

absl::Status WriteSafetensors(const std::string& path,
                              const std::vector<std::pair<std::string, at::Tensor>>& tensors,
                              const std::map<std::string, std::string>& metadata) {
  struct Entry {
    const std::string* name;
    const at::Tensor* tensor;
    const DtypeSpec* spec;
    uint64_t nbytes;
  };
  std::vector<Entry> entries;
  entries.reserve(tensors.size());
  std::set<absl::string_view> names;
  for (const auto& [name, tensor] : tensors) {
    const std::string where = absl::StrCat("tensor ", name, " for ", path);
    if (name == kMetadataKey) {
      return absl::InvalidArgumentError(
          absl::StrCat("cannot write a tensor named __metadata__ to ", path));
    }
    if (!names.insert(name).second) {
      return absl::InvalidArgumentError(
          absl::StrCat("tensor ", name, " appears twice in the tensors for ", path));
    }
    if (!tensor.defined()) {
      return absl::InvalidArgumentError(absl::StrCat(where, " is undefined"));
    }
    if (tensor.layout() != c10::kStrided || tensor.is_quantized()) {
      return absl::InvalidArgumentError(
          absl::StrCat(where, " is not a dense tensor (sparse/quantized tensors cannot be saved)"));
    }
    const DtypeSpec* spec = FindDtype(tensor.scalar_type());
    if (spec == nullptr) {
      return absl::InvalidArgumentError(absl::StrCat(where, " has dtype ",
                                                     c10::toString(tensor.scalar_type()),
                                                     ", which safetensors cannot store"));
    }
    uint64_t nbytes = 0;
    if (!CheckedMul(static_cast<uint64_t>(tensor.numel()), spec->size, &nbytes)) {
      return absl::InvalidArgumentError(absl::StrCat(where, " is too large"));
    }
    entries.push_back({&name, &tensor, spec, nbytes});
  }
  // The Python writer's order: descending dtype alignment, then name.
  std::sort(entries.begin(), entries.end(), [](const Entry& a, const Entry& b) {
    if (a.spec->rank != b.spec->rank) return a.spec->rank > b.spec->rank;
    return *a.name < *b.name;
  });

  nlohmann::ordered_json header = nlohmann::ordered_json::object();
  if (!metadata.empty()) {
    nlohmann::ordered_json meta = nlohmann::ordered_json::object();
    for (const auto& [key, value] : metadata) meta[key] = value;
    header[kMetadataKey] = std::move(meta);
  }
  uint64_t offset = 0;
  for (const Entry& e : entries) {
    nlohmann::ordered_json info = nlohmann::ordered_json::object();
    info["dtype"] = e.spec->name;
    info["shape"] = e.tensor->sizes().vec();
    info["data_offsets"] = {offset, offset + e.nbytes};
    header[*e.name] = std::move(info);
    offset += e.nbytes;
  }
  std::string header_text;
  try {
    header_text = header.dump(-1, ' ', false, nlohmann::ordered_json::error_handler_t::strict);
  } catch (const nlohmann::ordered_json::exception& e) {
    return absl::InvalidArgumentError(
        absl::StrCat("tensor names and metadata for ", path, " must be valid UTF-8: ", e.what()));
  }
  // Pad so the data buffer starts 8-byte aligned, which keeps every tensor aligned given the order.
  header_text.append((8 - header_text.size() % 8) % 8, ' ');
  const uint64_t header_len = header_text.size();

  AtomicFileWriter out(path);
  VIPER_RETURN_IF_ERROR(out.Open());
  VIPER_RETURN_IF_ERROR(out.Write(&header_len, 8));
  VIPER_RETURN_IF_ERROR(out.Write(header_text.data(), header_text.size()));
  for (const Entry& e : entries) {
    if (e.nbytes == 0) continue;
    // One tensor at a time, so a GPU or strided model needs only one extra CPU copy in flight.
    absl::StatusOr<at::Tensor> cpu =
        TorchCall(absl::StrCat("preparing tensor ", *e.name, " for ", path),
                  [&]() { return e.tensor->detach().to(c10::kCPU).contiguous(); });
    if (!cpu.ok()) return cpu.status();
    VIPER_RETURN_IF_ERROR(out.Write(cpu->data_ptr(), e.nbytes));
  }
  return out.Commit();
}

// ---------------------------------------------------------------------------------------------
// CheckpointTensors

absl::StatusOr<CheckpointTensors> CheckpointTensors::OpenFile(const std::string& path) {
  VIPER_ASSIGN_OR_RETURN(std::shared_ptr<SafetensorsFile> file, SafetensorsFile::Open(path));
  CheckpointTensors out;
  out.source_ = path;
  for (const std::string& name : file->names()) out.files_by_name_.emplace(name, file);
  return out;
}

absl::StatusOr<CheckpointTensors> CheckpointTensors::OpenFolder(const std::string& dir) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) {
    return absl::NotFoundError(absl::StrCat("checkpoint folder ", dir, " does not exist"));
  }
  const fs::path root(dir);
  const fs::path single = root / "model.safetensors";
  if (fs::exists(single, ec)) return OpenFile(single.string());

  const fs::path index_path = root / "model.safetensors.index.json";
  const std::string index_name = index_path.string();
  if (!fs::exists(index_path, ec)) {
    if (fs::exists(root / "pytorch_model.bin", ec) ||
        fs::exists(root / "pytorch_model.bin.index.json", ec)) {
      return absl::UnimplementedError(
          absl::StrCat(dir,
                       " holds only pickled PyTorch weights (pytorch_model.bin); convert them to "
                       "safetensors"));
    }
    return absl::NotFoundError(
        absl::StrCat("no model.safetensors or model.safetensors.index.json in ", dir));
  }
  VIPER_ASSIGN_OR_RETURN(std::string text, ReadSmallFile(index_name, kMaxHeaderBytes));
  Json index;
  try {
    index = Json::parse(text);
  } catch (const Json::exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(index_name, " is not valid JSON: ", e.what()));
  }
  if (!index.is_object()) {
    return absl::InvalidArgumentError(absl::StrCat(index_name, " is not a JSON object"));
  }
  if (auto meta = index.find("metadata"); meta != index.end() && !meta->is_null()) {
    // total_size is informational (writers disagree on how to count it), so only its type is
    // checked.
    if (!meta->is_object()) {
      return absl::InvalidArgumentError(
          absl::StrCat("'metadata' in ", index_name, " must be an object"));
    }
    if (auto total = meta->find("total_size"); total != meta->end() && !total->is_number()) {
      return absl::InvalidArgumentError(
          absl::StrCat("'metadata.total_size' in ", index_name, " must be a number"));
    }
  }
  auto weight_map = index.find("weight_map");
  if (weight_map == index.end() || !weight_map->is_object()) {
    return absl::InvalidArgumentError(absl::StrCat(index_name, " has no 'weight_map' object"));
  }
  std::map<std::string, std::vector<std::string>> names_by_shard;
  for (auto& [name, shard] : weight_map->items()) {
    if (!shard.is_string()) {
      return absl::InvalidArgumentError(absl::StrCat("weight_map entry for tensor ", name, " in ",
                                                     index_name, " must be a file name"));
    }
    const std::string shard_name = shard.get<std::string>();
    const fs::path rel(shard_name);
    bool escapes = rel.empty() || rel.is_absolute();
    for (const fs::path& part : rel) escapes = escapes || part == "..";
    if (escapes) {
      return absl::InvalidArgumentError(absl::StrCat("weight_map in ", index_name,
                                                     " assigns tensor ", name, " to '", shard_name,
                                                     "', which is not a file inside ", dir));
    }
    names_by_shard[shard_name].push_back(name);
  }

  CheckpointTensors out;
  out.source_ = index_name;
  for (const auto& [shard_name, names] : names_by_shard) {
    const std::string shard_path = (root / shard_name).string();
    if (!fs::exists(shard_path, ec)) {
      return absl::NotFoundError(
          absl::StrCat("shard ", shard_path, " listed in ", index_name, " does not exist"));
    }
    absl::StatusOr<std::shared_ptr<SafetensorsFile>> file = SafetensorsFile::Open(shard_path);
    if (!file.ok()) {
      return absl::Status(
          file.status().code(),
          absl::StrCat(file.status().message(), " (shard listed in ", index_name, ")"));
    }
    for (const std::string& name : names) {
      if (!(*file)->Has(name)) {
        return absl::InvalidArgumentError(absl::StrCat("shard ", shard_path,
                                                       " does not contain tensor ", name,
                                                       ", which ", index_name, " assigns to it"));
      }
      out.files_by_name_.emplace(name, *file);
    }
  }
  return out;
}

bool CheckpointTensors::Has(absl::string_view name) const {
  return files_by_name_.find(name) != files_by_name_.end();
}

std::vector<std::string> CheckpointTensors::names() const {
  std::vector<std::string> out;
  out.reserve(files_by_name_.size());
  for (const auto& [name, file] : files_by_name_) out.push_back(name);
  return out;
}

std::string CheckpointTensors::FileOf(absl::string_view name) const {
  auto it = files_by_name_.find(name);
  return it == files_by_name_.end() ? std::string() : it->second->path();
}

absl::StatusOr<std::shared_ptr<SafetensorsFile>> CheckpointTensors::FileFor(
    absl::string_view name) const {
  auto it = files_by_name_.find(name);
  if (it == files_by_name_.end()) {
    return absl::NotFoundError(absl::StrCat("tensor ", name, " not found in ", source_));
  }
  return it->second;
}

absl::StatusOr<at::Tensor> CheckpointTensors::Get(absl::string_view name) const {
  VIPER_ASSIGN_OR_RETURN(std::shared_ptr<SafetensorsFile> file, FileFor(name));
  return file->Get(name);
}

absl::StatusOr<TensorInfo> CheckpointTensors::Info(absl::string_view name) const {
  VIPER_ASSIGN_OR_RETURN(std::shared_ptr<SafetensorsFile> file, FileFor(name));
  return file->Info(name);
}

absl::StatusOr<at::Tensor> CheckpointTensors::GetChecked(absl::string_view name,
                                                         const std::vector<int64_t>& expected_shape,
                                                         c10::ScalarType target_dtype) const {
  VIPER_ASSIGN_OR_RETURN(std::shared_ptr<SafetensorsFile> file, FileFor(name));
  VIPER_ASSIGN_OR_RETURN(TensorInfo info, file->Info(name));
  bool shape_ok = info.shape.size() == expected_shape.size();
  for (size_t i = 0; shape_ok && i < expected_shape.size(); ++i) {
    shape_ok = expected_shape[i] == -1 || expected_shape[i] == info.shape[i];
  }
  if (!shape_ok) {
    return absl::InvalidArgumentError(absl::StrCat("tensor ", name, " in ", file->path(),
                                                   " has shape ", ShapeString(info.shape),
                                                   ", expected ", ShapeString(expected_shape)));
  }
  VIPER_ASSIGN_OR_RETURN(at::Tensor tensor, file->Get(name));
  const c10::ScalarType have = tensor.scalar_type();
  if (have == target_dtype) return tensor;
  const bool both_float = c10::isFloatingType(have) && c10::isFloatingType(target_dtype);
  const bool both_int = c10::isIntegralType(have, /*includeBool=*/false) &&
                        c10::isIntegralType(target_dtype, /*includeBool=*/false);
  if (!both_float && !both_int) {
    return absl::InvalidArgumentError(
        absl::StrCat("tensor ", name, " in ", file->path(), " has dtype ", info.dtype,
                     ", which is not converted to ", c10::toString(target_dtype)));
  }
  return TorchCall(absl::StrCat("converting tensor ", name, " in ", file->path()),
                   [&]() { return tensor.to(target_dtype); });
}

absl::Status WriteShardedSafetensors(const std::string& dir,
                                     const std::vector<std::pair<std::string, at::Tensor>>& tensors,
                                     uint64_t max_shard_bytes,
                                     const std::map<std::string, std::string>& metadata) {
  if (max_shard_bytes == 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_shard_bytes for ", dir, " must be positive"));
  }
  // Cross-shard duplicates would make the weight_map ambiguous; WriteSafetensors sees one shard.
  std::set<absl::string_view> seen;
  std::vector<std::vector<std::pair<std::string, at::Tensor>>> shards(1);
  uint64_t shard_bytes = 0;
  uint64_t total_bytes = 0;
  for (const auto& entry : tensors) {
    if (!seen.insert(entry.first).second) {
      return absl::InvalidArgumentError(
          absl::StrCat("tensor ", entry.first, " appears twice in the tensors for ", dir));
    }
    if (!entry.second.defined()) {
      return absl::InvalidArgumentError(
          absl::StrCat("tensor ", entry.first, " for ", dir, " is undefined"));
    }
    const uint64_t nbytes =
        static_cast<uint64_t>(entry.second.numel()) * entry.second.element_size();
    if (!shards.back().empty() && shard_bytes + nbytes > max_shard_bytes) {
      shards.emplace_back();
      shard_bytes = 0;
    }
    shards.back().push_back(entry);
    shard_bytes += nbytes;
    total_bytes += nbytes;
  }
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) {
    return absl::InternalError(absl::StrCat("cannot create folder ", dir, ": ", ec.message()));
  }
  Json weight_map = Json::object();
  const size_t count = shards.size();
  for (size_t i = 0; i < count; ++i) {
    const std::string file_name = absl::StrFormat("model-%05d-of-%05d.safetensors", i + 1, count);
    VIPER_RETURN_IF_ERROR(
        WriteSafetensors((fs::path(dir) / file_name).string(), shards[i], metadata));
    for (const auto& entry : shards[i]) weight_map[entry.first] = file_name;
  }
  Json index = {{"metadata", {{"total_size", total_bytes}}}, {"weight_map", weight_map}};
  std::string text;
  try {
    text = index.dump(2, ' ', false, Json::error_handler_t::strict) + "\n";
  } catch (const Json::exception& e) {
    return absl::InvalidArgumentError(
        absl::StrCat("tensor names for ", dir, " must be valid UTF-8: ", e.what()));
  }
  AtomicFileWriter out((fs::path(dir) / "model.safetensors.index.json").string());
  VIPER_RETURN_IF_ERROR(out.Open());
  VIPER_RETURN_IF_ERROR(out.Write(text.data(), text.size()));
  return out.Commit();
}

}  // namespace viper::models
