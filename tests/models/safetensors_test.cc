#include "models/formats/safetensors.h"

#include <ATen/core/Tensor.h>
#include <ATen/ops/arange.h>
#include <ATen/ops/empty.h>
#include <ATen/ops/ones.h>
#include <ATen/ops/scalar_tensor.h>
#include <ATen/ops/zeros.h>
#include <stdlib.h>

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <initializer_list>
#include <iterator>
#include <limits>
#include <nlohmann/json.hpp>
#include <ostream>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace viper::models {
namespace {

namespace fs = std::filesystem;
using ::testing::ElementsAre;
using ::testing::HasSubstr;

using NamedTensors = std::vector<std::pair<std::string, at::Tensor>>;

std::string LE64(uint64_t v) {
  std::string out(8, '\0');
  for (int i = 0; i < 8; ++i) out[i] = static_cast<char>((v >> (8 * i)) & 0xff);
  return out;
}

// A file assembled by hand: length prefix, header text as given, data bytes.
std::string Assemble(const std::string& header, const std::string& data) {
  return LE64(header.size()) + header + data;
}

std::string Bytes(const at::Tensor& t) {
  at::Tensor c = t.contiguous();
  return std::string(static_cast<const char*>(c.data_ptr()), c.numel() * c.element_size());
}

template <typename T>
at::Tensor Values(std::initializer_list<T> values, at::ScalarType type) {
  at::Tensor t = at::empty({static_cast<int64_t>(values.size())}, type);
  std::copy(values.begin(), values.end(), t.data_ptr<T>());
  return t;
}

std::string ReadAll(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

void WriteAll(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

class SafetensorsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    std::string pattern = ::testing::TempDir() + "safetensors_test_XXXXXX";
    ASSERT_NE(::mkdtemp(pattern.data()), nullptr);
    dir_ = pattern;
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  std::string Path(const std::string& name) const { return (fs::path(dir_) / name).string(); }

  std::string dir_;
};

// ---------------------------------------------------------------------------------------------
// Round trips through our own writer.

struct DtypeCase {
  const char* name;
  at::Tensor tensor;
};

std::vector<DtypeCase> EveryTorchDtype() {
  const at::Tensor f = at::arange(24, at::kFloat).mul(0.37).sub(4.1).reshape({2, 3, 4});
  const at::Tensor i = at::arange(12, at::kLong).sub(6).reshape({3, 4});
  return {
      {"F32", f},
      {"F16", f.to(at::kHalf)},
      {"BF16", f.to(at::kBFloat16)},
      {"F64", f.to(at::kDouble).mul(1e-300)},
      {"I64", i.mul(int64_t{1000000007} * 1000003)},
      {"I32", i.mul(100000007).to(at::kInt)},
      {"I16", i.mul(5003).to(at::kShort)},
      {"I8", i.mul(21).to(at::kChar)},
      {"U8", at::arange(0, 256, 17, at::kLong).to(at::kByte)},
      {"BOOL", at::arange(7, at::kLong).remainder(3).eq(0)},
  };
}

TEST_F(SafetensorsTest, RoundTripsEveryTorchDtypeWithExactBytes) {
  NamedTensors tensors;
  for (const DtypeCase& c : EveryTorchDtype()) tensors.emplace_back(c.name, c.tensor);
  tensors.emplace_back("scalar", at::scalar_tensor(2.5, at::kFloat));
  tensors.emplace_back("empty", at::zeros({0, 3}, at::kHalf));
  tensors.emplace_back("transposed", at::arange(6, at::kFloat).reshape({2, 3}).t());
  const std::string path = Path("all.safetensors");
  ASSERT_TRUE(WriteSafetensors(path, tensors, {{"format", "pt"}, {"note", "x"}}).ok());

  auto file = SafetensorsFile::Open(path);
  ASSERT_TRUE(file.ok()) << file.status();
  EXPECT_EQ((*file)->metadata(),
            (std::map<std::string, std::string>{{"format", "pt"}, {"note", "x"}}));
  std::vector<std::string> expected_names;
  for (const auto& [name, t] : tensors) expected_names.push_back(name);
  std::sort(expected_names.begin(), expected_names.end());
  EXPECT_EQ((*file)->names(), expected_names);

  for (const auto& [name, original] : tensors) {
    SCOPED_TRACE(name);
    auto info = (*file)->Info(name);
    ASSERT_TRUE(info.ok()) << info.status();
    EXPECT_EQ(info->dtype, *SafetensorsDtypeName(original.scalar_type()));
    EXPECT_EQ(info->shape, original.sizes().vec());
    EXPECT_EQ(std::string(reinterpret_cast<const char*>(info->bytes.data()), info->bytes.size()),
              Bytes(original));
    auto loaded = (*file)->Get(name);
    ASSERT_TRUE(loaded.ok()) << loaded.status();
    EXPECT_EQ(loaded->scalar_type(), original.scalar_type());
    EXPECT_EQ(loaded->sizes(), original.sizes());
    EXPECT_EQ(Bytes(*loaded), Bytes(original));
  }
  for (const DtypeCase& c : EveryTorchDtype()) {
    EXPECT_EQ((*file)->Info(c.name)->dtype, c.name);
  }
}

// ---------------------------------------------------------------------------------------------
// Files assembled from the specification, independent of our writer.

// Two tensors, `__metadata__` {"format": "pt"}, laid out as the Python writer does: F32 "b" =
// [1.0, -2.0] first (larger alignment), then I16 "a" = [1, -1, 256]; header 139 bytes of compact
// JSON + 5 spaces = 144 (0x90) so the data starts 8-byte aligned.
const char kGoldenHeader[] =
    R"({"__metadata__":{"format":"pt"},"b":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},)"
    R"("a":{"dtype":"I16","shape":[3],"data_offsets":[8,14]}}     )";
const std::string& GoldenFile() {
  static const std::string* golden =
      new std::string(std::string("\x90\x00\x00\x00\x00\x00\x00\x00", 8) + kGoldenHeader +
                      std::string("\x00\x00\x80\x3f"  // 1.0f
                                  "\x00\x00\x00\xc0"  // -2.0f
                                  "\x01\x00"          // 1
                                  "\xff\xff"          // -1
                                  "\x00\x01",         // 256
                                  14));
  return *golden;
}

TEST_F(SafetensorsTest, ReadsHandAssembledGoldenFile) {
  ASSERT_EQ(GoldenFile().size(), 8u + 144u + 14u);
  const std::string path = Path("golden.safetensors");
  WriteAll(path, GoldenFile());
  auto file = SafetensorsFile::Open(path);
  ASSERT_TRUE(file.ok()) << file.status();
  EXPECT_THAT((*file)->names(), ElementsAre("a", "b"));
  EXPECT_EQ((*file)->metadata().at("format"), "pt");
  auto b = (*file)->Get("b");
  ASSERT_TRUE(b.ok()) << b.status();
  ASSERT_EQ(b->scalar_type(), at::kFloat);
  EXPECT_THAT(std::vector<float>(b->data_ptr<float>(), b->data_ptr<float>() + 2),
              ElementsAre(1.0f, -2.0f));
  auto a = (*file)->Get("a");
  ASSERT_TRUE(a.ok()) << a.status();
  ASSERT_EQ(a->scalar_type(), at::kShort);
  EXPECT_THAT(std::vector<int16_t>(a->data_ptr<int16_t>(), a->data_ptr<int16_t>() + 3),
              ElementsAre(1, -1, 256));
  auto info = (*file)->Info("a");
  ASSERT_TRUE(info.ok());
  EXPECT_EQ(info->data_begin, 8u);
  EXPECT_EQ(info->data_end, 14u);
}

TEST_F(SafetensorsTest, WriterMatchesGoldenBytes) {
  const at::Tensor a = Values<int16_t>({1, -1, 256}, at::kShort);
  const at::Tensor b = Values<float>({1.0f, -2.0f}, at::kFloat);
  const std::string path = Path("written.safetensors");
  ASSERT_TRUE(WriteSafetensors(path, {{"a", a}, {"b", b}}, {{"format", "pt"}}).ok());
  EXPECT_EQ(ReadAll(path), GoldenFile());
  EXPECT_FALSE(fs::exists(path + ".tmp"));
}

TEST_F(SafetensorsTest, ReadsEntriesInAnyOrderWithUnknownFieldsAndZeroSizedTensors) {
  // Keys out of writer order, an extra field, whitespace, and two empty tensors at one offset.
  const std::string header =
      R"(  { "z" : {"data_offsets":[4,4], "shape":[0], "dtype":"F32", "extra": 1},)"
      R"( "y": {"shape": [0, 2], "dtype": "I64", "data_offsets": [4, 4]},)"
      R"( "x": {"shape": [], "dtype": "I32", "data_offsets": [0, 4]} }   )";
  const std::string path = Path("loose.safetensors");
  WriteAll(path, Assemble(header, std::string("\x07\x00\x00\x00", 4)));
  auto file = SafetensorsFile::Open(path);
  ASSERT_TRUE(file.ok()) << file.status();
  EXPECT_THAT((*file)->names(), ElementsAre("x", "y", "z"));
  auto x = (*file)->Get("x");
  ASSERT_TRUE(x.ok()) << x.status();
  EXPECT_EQ(x->dim(), 0);
  EXPECT_EQ(x->item<int32_t>(), 7);
  auto y = (*file)->Get("y");
  ASSERT_TRUE(y.ok()) << y.status();
  EXPECT_EQ(y->sizes().vec(), (std::vector<int64_t>{0, 2}));
}

TEST_F(SafetensorsTest, MisalignedDataIsCopied) {
  // A 54-byte header puts the F32 data at file offset 62, which is not 4-byte aligned.
  const std::string header = R"({"x":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})";
  ASSERT_EQ(header.size(), 54u);
  const std::string path = Path("misaligned.safetensors");
  WriteAll(path, Assemble(header, std::string("\x00\x00\x40\x40\x00\x00\x80\xbf", 8)));
  auto file = SafetensorsFile::Open(path);
  ASSERT_TRUE(file.ok()) << file.status();
  auto x = (*file)->Get("x");
  ASSERT_TRUE(x.ok()) << x.status();
  const uint8_t* p = static_cast<const uint8_t*>(x->data_ptr());
  const uint8_t* begin = (*file)->mapping_data();
  EXPECT_FALSE(p >= begin && p < begin + (*file)->mapping_size());
  EXPECT_EQ(reinterpret_cast<uintptr_t>(p) % alignof(float), 0u);
  EXPECT_THAT(std::vector<float>(x->data_ptr<float>(), x->data_ptr<float>() + 2),
              ElementsAre(3.0f, -1.0f));
}

TEST_F(SafetensorsTest, UnsignedTypesAreWidenedExactly) {
  const std::string header = R"({"u16":{"dtype":"U16","shape":[2],"data_offsets":[0,4]},)"
                             R"("u32":{"dtype":"U32","shape":[1],"data_offsets":[4,8]},)"
                             R"("u64":{"dtype":"U64","shape":[1],"data_offsets":[8,16]}})";
  const std::string data = std::string("\xff\xff\x01\x00", 4) + std::string("\xff\xff\xff\xff", 4) +
                           std::string("\xff\xff\xff\xff\xff\xff\xff\x7f", 8);
  const std::string path = Path("unsigned.safetensors");
  WriteAll(path, Assemble(header, data));
  auto file = SafetensorsFile::Open(path);
  ASSERT_TRUE(file.ok()) << file.status();
  EXPECT_EQ((*file)->Info("u16")->dtype, "U16");
  auto u16 = (*file)->Get("u16");
  ASSERT_TRUE(u16.ok()) << u16.status();
  ASSERT_EQ(u16->scalar_type(), at::kInt);
  EXPECT_THAT(std::vector<int32_t>(u16->data_ptr<int32_t>(), u16->data_ptr<int32_t>() + 2),
              ElementsAre(65535, 1));
  auto u32 = (*file)->Get("u32");
  ASSERT_TRUE(u32.ok()) << u32.status();
  ASSERT_EQ(u32->scalar_type(), at::kLong);
  EXPECT_EQ(u32->data_ptr<int64_t>()[0], int64_t{4294967295});
  auto u64 = (*file)->Get("u64");
  ASSERT_TRUE(u64.ok()) << u64.status();
  EXPECT_EQ(u64->data_ptr<int64_t>()[0], std::numeric_limits<int64_t>::max());
}

TEST_F(SafetensorsTest, U64BeyondInt64IsOutOfRange) {
  const std::string path = Path("u64.safetensors");
  WriteAll(path, Assemble(R"({"big":{"dtype":"U64","shape":[1],"data_offsets":[0,8]}})",
                          std::string(8, '\xff')));
  auto file = SafetensorsFile::Open(path);
  ASSERT_TRUE(file.ok()) << file.status();
  auto big = (*file)->Get("big");
  ASSERT_FALSE(big.ok());
  EXPECT_EQ(big.status().code(), absl::StatusCode::kOutOfRange);
  EXPECT_THAT(big.status().message(), HasSubstr("big"));
  EXPECT_THAT(big.status().message(), HasSubstr(path));
}

TEST_F(SafetensorsTest, BoolBytesOtherThanZeroOrOneAreRejected) {
  const std::string path = Path("bool.safetensors");
  WriteAll(path, Assemble(R"({"m":{"dtype":"BOOL","shape":[2],"data_offsets":[0,2]}})",
                          std::string("\x01\x02", 2)));
  auto file = SafetensorsFile::Open(path);
  ASSERT_TRUE(file.ok()) << file.status();
  auto m = (*file)->Get("m");
  ASSERT_FALSE(m.ok());
  EXPECT_THAT(m.status().message(), HasSubstr("tensor m in " + path));
}

// ---------------------------------------------------------------------------------------------
// Zero copy.

TEST_F(SafetensorsTest, GetIsAViewIntoTheMappingThatKeepsItAlive) {
  const std::string path = Path("view.safetensors");
  const at::Tensor w = at::arange(64, at::kFloat).reshape({8, 8});
  ASSERT_TRUE(WriteSafetensors(path, {{"w", w}, {"h", w.to(at::kHalf)}}).ok());
  auto opened = SafetensorsFile::Open(path);
  ASSERT_TRUE(opened.ok()) << opened.status();
  std::shared_ptr<SafetensorsFile> file = std::move(*opened);
  const uint8_t* begin = file->mapping_data();
  const uint8_t* end = begin + file->mapping_size();
  EXPECT_EQ(file->mapping_size(), fs::file_size(path));

  at::Tensor view = *file->Get("w");
  at::Tensor half = *file->Get("h");
  for (const at::Tensor* t : {&view, &half}) {
    const uint8_t* p = static_cast<const uint8_t*>(t->data_ptr());
    EXPECT_TRUE(p >= begin && p + t->numel() * t->element_size() <= end);
  }
  EXPECT_EQ(file.use_count(), 3);  // ours + one per view

  at::Tensor copy = *file->GetCopy("w");
  const uint8_t* cp = static_cast<const uint8_t*>(copy.data_ptr());
  EXPECT_FALSE(cp >= begin && cp < end);
  copy.add_(1);  // an owned copy is writable

  std::weak_ptr<SafetensorsFile> weak = file;
  file.reset();
  ASSERT_FALSE(weak.expired());  // the views hold the mapping
  EXPECT_TRUE(view.equal(w));
  EXPECT_TRUE(half.equal(w.to(at::kHalf)));
  view = at::Tensor();
  half = at::Tensor();
  EXPECT_TRUE(weak.expired());
}

// ---------------------------------------------------------------------------------------------
// Garbled files: every one a clean error that names the file.

struct BadFile {
  std::string label;
  std::string bytes;
  absl::StatusCode code;
  std::string message_part;
};

// Readable failure output instead of a byte dump.
void PrintTo(const BadFile& bad, std::ostream* os) { *os << bad.label; }

std::string OneTensor(const std::string& entry, size_t data_bytes) {
  return Assemble(absl::StrCat(R"({"t":)", entry, "}"), std::string(data_bytes, '\0'));
}

std::vector<BadFile> BadFiles() {
  const auto kInvalid = absl::StatusCode::kInvalidArgument;
  std::string truncated = GoldenFile();
  truncated.resize(truncated.size() - 3);
  return {
      {"empty", "", kInvalid, "8-byte header length"},
      {"shorter_than_length_prefix", std::string("\x10\x00\x00", 3), kInvalid, "8-byte"},
      {"truncated", truncated, kInvalid, "run past the end of the 11-byte data buffer"},
      {"header_length_beyond_file", LE64(1000) + "{}", kInvalid, "header length 1000 in"},
      {"header_length_absurd", LE64(uint64_t{1} << 63) + "{}", kInvalid, "exceeds"},
      {"invalid_json", Assemble(R"({"t":{"dtype":"F32",)", ""), kInvalid, "not valid JSON"},
      {"invalid_utf8", Assemble("{\"\xff\":1}", ""), kInvalid, "not valid JSON"},
      {"non_object_header", Assemble("[1,2,3]", ""), kInvalid, "not a JSON object (got array)"},
      {"entry_not_object", Assemble(R"({"t":5})", ""), kInvalid, "entry must be an object"},
      {"missing_dtype", OneTensor(R"({"shape":[1],"data_offsets":[0,4]})", 4), kInvalid, "'dtype'"},
      {"offsets_not_pair", OneTensor(R"({"dtype":"F32","shape":[1],"data_offsets":[0]})", 4),
       kInvalid, "data_offsets"},
      {"offsets_out_of_range", OneTensor(R"({"dtype":"F32","shape":[2],"data_offsets":[8,16]})", 8),
       kInvalid, "run past the end"},
      {"begin_after_end", OneTensor(R"({"dtype":"F32","shape":[0],"data_offsets":[4,0]})", 4),
       kInvalid, "begin after they end"},
      {"fractional_offset", OneTensor(R"({"dtype":"F32","shape":[1],"data_offsets":[0,4.0]})", 4),
       kInvalid, "non-negative integer"},
      {"size_mismatch", OneTensor(R"({"dtype":"F32","shape":[3],"data_offsets":[0,8]})", 8),
       kInvalid, "needs 12 bytes"},
      {"negative_shape", OneTensor(R"({"dtype":"F32","shape":[-1],"data_offsets":[0,0]})", 0),
       kInvalid, "shape entry must be a non-negative integer"},
      {"shape_overflow",
       OneTensor(R"({"dtype":"F32","shape":[4294967296,4294967296,16],"data_offsets":[0,0]})", 0),
       kInvalid, "overflows"},
      {"unknown_dtype", OneTensor(R"({"dtype":"F99","shape":[1],"data_offsets":[0,4]})", 4),
       kInvalid, "unknown dtype 'F99'"},
      {"fp8_dtype", OneTensor(R"({"dtype":"F8_E4M3","shape":[4],"data_offsets":[0,4]})", 4),
       absl::StatusCode::kUnimplemented, "F8_E4M3"},
      {"overlapping_tensors",
       Assemble(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},)"
                R"("b":{"dtype":"F32","shape":[2],"data_offsets":[4,12]}})",
                std::string(12, '\0')),
       kInvalid, "tensors a and b in"},
      {"hole_between_tensors",
       Assemble(R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},)"
                R"("b":{"dtype":"F32","shape":[1],"data_offsets":[8,12]}})",
                std::string(12, '\0')),
       kInvalid, "bytes [4, 8) of its data buffer unused"},
      {"trailing_bytes", OneTensor(R"({"dtype":"F32","shape":[1],"data_offsets":[0,4]})", 8),
       kInvalid, "4 bytes after the last tensor"},
      {"duplicate_name",
       Assemble(R"({"t":{"dtype":"U8","shape":[1],"data_offsets":[0,1]},)"
                R"("t":{"dtype":"U8","shape":[1],"data_offsets":[1,2]}})",
                std::string(2, '\0')),
       kInvalid, "lists t more than once"},
      {"metadata_not_string", Assemble(R"({"__metadata__":{"format":1}})", ""), kInvalid,
       "must map to a string"},
      {"metadata_not_object", Assemble(R"({"__metadata__":[]})", ""), kInvalid,
       "must be an object"},
  };
}

class BadFileTest : public SafetensorsTest, public ::testing::WithParamInterface<BadFile> {};

TEST_P(BadFileTest, IsACleanErrorNamingTheFile) {
  const BadFile& bad = GetParam();
  const std::string path = Path(bad.label + ".safetensors");
  WriteAll(path, bad.bytes);
  auto file = SafetensorsFile::Open(path);
  ASSERT_FALSE(file.ok());
  EXPECT_EQ(file.status().code(), bad.code) << file.status();
  EXPECT_THAT(file.status().message(), HasSubstr(path));
  EXPECT_THAT(file.status().message(), HasSubstr(bad.message_part));
}

INSTANTIATE_TEST_SUITE_P(Garbled, BadFileTest, ::testing::ValuesIn(BadFiles()),
                         [](const auto& info) { return info.param.label; });

TEST_F(SafetensorsTest, MissingFileAndFolderAreErrors) {
  auto missing = SafetensorsFile::Open(Path("nope.safetensors"));
  ASSERT_FALSE(missing.ok());
  EXPECT_EQ(missing.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(missing.status().message(), HasSubstr(Path("nope.safetensors")));
  auto folder = SafetensorsFile::Open(dir_);
  ASSERT_FALSE(folder.ok());
  EXPECT_THAT(folder.status().message(), HasSubstr("not a regular file"));
}

TEST_F(SafetensorsTest, UnknownTensorNameIsNotFound) {
  const std::string path = Path("golden.safetensors");
  WriteAll(path, GoldenFile());
  auto file = SafetensorsFile::Open(path);
  ASSERT_TRUE(file.ok());
  EXPECT_FALSE((*file)->Has("c"));
  auto c = (*file)->Get("c");
  ASSERT_FALSE(c.ok());
  EXPECT_EQ(c.status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(c.status().message(), "tensor c not found in " + path);
  EXPECT_FALSE((*file)->Info("c").ok());
}

// ---------------------------------------------------------------------------------------------
// Writer.

TEST_F(SafetensorsTest, WriterOrdersLikeThePythonWriterAndAlignsData) {
  const std::string path = Path("order.safetensors");
  const at::Tensor base = at::arange(3, at::kFloat);
  ASSERT_TRUE(WriteSafetensors(path, {{"z", base.to(at::kChar)},
                                      {"y", base.to(at::kDouble)},
                                      {"x", base.to(at::kHalf)},
                                      {"w", base},
                                      {"v", base.eq(1)},
                                      {"u", base.to(at::kBFloat16)},
                                      {"a", base}})
                  .ok());
  const std::string bytes = ReadAll(path);
  uint64_t n = 0;
  std::memcpy(&n, bytes.data(), 8);
  EXPECT_EQ(n % 8, 0u);
  const std::string header = bytes.substr(8, n);
  std::vector<std::pair<size_t, std::string>> order;
  for (const char* name : {"a", "u", "v", "w", "x", "y", "z"}) {
    const size_t at = header.find(absl::StrCat("\"", name, "\":{"));
    ASSERT_NE(at, std::string::npos) << name;
    order.emplace_back(at, name);
  }
  std::sort(order.begin(), order.end());
  std::vector<std::string> names;
  for (const auto& [at, name] : order) names.push_back(name);
  // F64, F32 (a, w), BF16, F16, I8, BOOL.
  EXPECT_THAT(names, ElementsAre("y", "a", "w", "u", "x", "z", "v"));
  auto file = SafetensorsFile::Open(path);
  ASSERT_TRUE(file.ok()) << file.status();
  for (const std::string& name : (*file)->names()) {
    at::Tensor t = *(*file)->Get(name);
    EXPECT_EQ(reinterpret_cast<uintptr_t>(t.data_ptr()) % t.element_size(), 0u) << name;
  }
}

TEST_F(SafetensorsTest, WriterRejectsBadInputWithoutLeavingFiles) {
  const std::string path = Path("bad.safetensors");
  const at::Tensor t = at::zeros({2});
  struct Case {
    NamedTensors tensors;
    std::string message_part;
  };
  const std::vector<Case> cases = {
      {{{"a", t}, {"a", t}}, "tensor a appears twice"},
      {{{"__metadata__", t}}, "__metadata__"},
      {{{"u", at::Tensor()}}, "tensor u for " + path + " is undefined"},
      {{{"c", at::zeros({2}, at::kComplexFloat)}}, "ComplexFloat"},
      {{{std::string("bad\xff"), t}}, "UTF-8"},
  };
  for (const Case& c : cases) {
    absl::Status status = WriteSafetensors(path, c.tensors);
    ASSERT_FALSE(status.ok()) << c.message_part;
    EXPECT_THAT(status.message(), HasSubstr(path));
    EXPECT_THAT(status.message(), HasSubstr(c.message_part));
  }
  EXPECT_FALSE(fs::exists(path));
  EXPECT_FALSE(fs::exists(path + ".tmp"));

  const std::string nowhere = Path("no/such/dir/x.safetensors");
  absl::Status status = WriteSafetensors(nowhere, {{"a", t}});
  ASSERT_FALSE(status.ok());
  EXPECT_THAT(status.message(), HasSubstr(nowhere));
}

TEST_F(SafetensorsTest, WriterReplacesAnExistingFile) {
  const std::string path = Path("replace.safetensors");
  WriteAll(path, "old contents");
  ASSERT_TRUE(WriteSafetensors(path, {{"a", at::ones({4})}}).ok());
  auto file = SafetensorsFile::Open(path);
  ASSERT_TRUE(file.ok()) << file.status();
  EXPECT_THAT((*file)->names(), ElementsAre("a"));
  EXPECT_FALSE(fs::exists(path + ".tmp"));
}

// ---------------------------------------------------------------------------------------------
// Checkpoint folders.

NamedTensors FiveTensors() {
  NamedTensors out;
  for (int i = 0; i < 5; ++i) {
    out.emplace_back(absl::StrCat("model.layers.", i, ".mlp.up_proj.weight"),
                     at::arange(10, at::kFloat).add(10 * i));
  }
  return out;
}

TEST_F(SafetensorsTest, FolderWithSingleFile) {
  const NamedTensors tensors = FiveTensors();
  ASSERT_TRUE(WriteSafetensors(Path("model.safetensors"), tensors, {{"format", "pt"}}).ok());
  auto ckpt = CheckpointTensors::OpenFolder(dir_);
  ASSERT_TRUE(ckpt.ok()) << ckpt.status();
  EXPECT_EQ(ckpt->size(), 5u);
  for (const auto& [name, t] : tensors) {
    EXPECT_TRUE(ckpt->Has(name));
    EXPECT_EQ(ckpt->FileOf(name), Path("model.safetensors"));
    EXPECT_TRUE(ckpt->Get(name)->equal(t)) << name;
  }
}

TEST_F(SafetensorsTest, ShardedRoundTrip) {
  const NamedTensors tensors = FiveTensors();  // 40 bytes each
  ASSERT_TRUE(WriteShardedSafetensors(dir_, tensors, 100).ok());
  for (const char* shard : {"model-00001-of-00003.safetensors", "model-00002-of-00003.safetensors",
                            "model-00003-of-00003.safetensors"}) {
    EXPECT_TRUE(fs::exists(Path(shard))) << shard;
  }
  const nlohmann::json index = nlohmann::json::parse(ReadAll(Path("model.safetensors.index.json")));
  EXPECT_EQ(index["metadata"]["total_size"], 200);
  EXPECT_EQ(index["weight_map"]["model.layers.0.mlp.up_proj.weight"],
            "model-00001-of-00003.safetensors");
  EXPECT_EQ(index["weight_map"]["model.layers.1.mlp.up_proj.weight"],
            "model-00001-of-00003.safetensors");
  EXPECT_EQ(index["weight_map"]["model.layers.2.mlp.up_proj.weight"],
            "model-00002-of-00003.safetensors");
  EXPECT_EQ(index["weight_map"]["model.layers.4.mlp.up_proj.weight"],
            "model-00003-of-00003.safetensors");
  auto shard = SafetensorsFile::Open(Path("model-00002-of-00003.safetensors"));
  ASSERT_TRUE(shard.ok());
  EXPECT_EQ((*shard)->metadata().at("format"), "pt");

  auto ckpt = CheckpointTensors::OpenFolder(dir_);
  ASSERT_TRUE(ckpt.ok()) << ckpt.status();
  EXPECT_EQ(ckpt->source(), Path("model.safetensors.index.json"));
  EXPECT_EQ(ckpt->size(), 5u);
  for (const auto& [name, t] : tensors) {
    auto got = ckpt->Get(name);
    ASSERT_TRUE(got.ok()) << got.status();
    EXPECT_EQ(Bytes(*got), Bytes(t)) << name;
  }
  EXPECT_EQ(ckpt->FileOf("model.layers.3.mlp.up_proj.weight"),
            Path("model-00002-of-00003.safetensors"));
}

TEST_F(SafetensorsTest, MissingShardIsNamed) {
  ASSERT_TRUE(WriteShardedSafetensors(dir_, FiveTensors(), 100).ok());
  fs::remove(Path("model-00002-of-00003.safetensors"));
  auto ckpt = CheckpointTensors::OpenFolder(dir_);
  ASSERT_FALSE(ckpt.ok());
  EXPECT_EQ(ckpt.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(ckpt.status().message(), HasSubstr(Path("model-00002-of-00003.safetensors")));
  EXPECT_THAT(ckpt.status().message(), HasSubstr("model.safetensors.index.json"));
}

TEST_F(SafetensorsTest, ShardWithoutAClaimedTensorIsAnError) {
  ASSERT_TRUE(WriteShardedSafetensors(dir_, FiveTensors(), 1000).ok());
  nlohmann::json index = nlohmann::json::parse(ReadAll(Path("model.safetensors.index.json")));
  index["weight_map"]["lm_head.weight"] = "model-00001-of-00001.safetensors";
  WriteAll(Path("model.safetensors.index.json"), index.dump());
  auto ckpt = CheckpointTensors::OpenFolder(dir_);
  ASSERT_FALSE(ckpt.ok());
  EXPECT_THAT(ckpt.status().message(), HasSubstr("does not contain tensor lm_head.weight"));
  EXPECT_THAT(ckpt.status().message(), HasSubstr(Path("model-00001-of-00001.safetensors")));
}

TEST_F(SafetensorsTest, BadIndexFilesAreNamed) {
  const std::string index = Path("model.safetensors.index.json");
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"{not json", "not valid JSON"},
      {"[]", "not a JSON object"},
      {R"({"metadata":{}})", "no 'weight_map'"},
      {R"({"weight_map":{"a":1}})", "must be a file name"},
      {R"({"weight_map":{"a":"../outside.safetensors"}})", "not a file inside"},
      {R"({"metadata":{"total_size":"big"},"weight_map":{}})", "total_size"},
  };
  for (const auto& [text, part] : cases) {
    WriteAll(index, text);
    auto ckpt = CheckpointTensors::OpenFolder(dir_);
    ASSERT_FALSE(ckpt.ok()) << text;
    EXPECT_THAT(ckpt.status().message(), HasSubstr(index)) << text;
    EXPECT_THAT(ckpt.status().message(), HasSubstr(part)) << text;
  }
}

TEST_F(SafetensorsTest, FolderWithoutWeights) {
  auto empty = CheckpointTensors::OpenFolder(dir_);
  ASSERT_FALSE(empty.ok());
  EXPECT_EQ(empty.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(empty.status().message(), HasSubstr(dir_));
  auto missing = CheckpointTensors::OpenFolder(Path("absent"));
  ASSERT_FALSE(missing.ok());
  EXPECT_THAT(missing.status().message(), HasSubstr(Path("absent")));
  WriteAll(Path("pytorch_model.bin"), "pickle");
  auto pickle = CheckpointTensors::OpenFolder(dir_);
  ASSERT_FALSE(pickle.ok());
  EXPECT_EQ(pickle.status().code(), absl::StatusCode::kUnimplemented);
}

TEST_F(SafetensorsTest, GetCheckedValidatesShapeAndConvertsDtype) {
  const at::Tensor w = at::arange(6, at::kFloat).reshape({2, 3}).to(at::kHalf);
  const std::string path = Path("model.safetensors");
  ASSERT_TRUE(WriteSafetensors(path, {{"w", w}, {"ids", at::arange(4, at::kLong)}}).ok());
  auto ckpt = CheckpointTensors::OpenFolder(dir_);
  ASSERT_TRUE(ckpt.ok()) << ckpt.status();

  auto wrong = ckpt->GetChecked("w", {3, 2}, at::kFloat);
  ASSERT_FALSE(wrong.ok());
  EXPECT_EQ(wrong.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(wrong.status().message(), "tensor w in " + path + " has shape [2,3], expected [3,2]");
  auto rank = ckpt->GetChecked("w", {6}, at::kFloat);
  ASSERT_FALSE(rank.ok());
  EXPECT_THAT(rank.status().message(), HasSubstr("has shape [2,3], expected [6]"));

  auto converted = ckpt->GetChecked("w", {2, 3}, at::kFloat);
  ASSERT_TRUE(converted.ok()) << converted.status();
  EXPECT_EQ(converted->scalar_type(), at::kFloat);
  EXPECT_TRUE(converted->equal(at::arange(6, at::kFloat).reshape({2, 3})));
  auto wildcard = ckpt->GetChecked("w", {-1, 3}, at::kHalf);
  ASSERT_TRUE(wildcard.ok()) << wildcard.status();
  EXPECT_EQ(wildcard->scalar_type(), at::kHalf);

  auto ints = ckpt->GetChecked("ids", {4}, at::kInt);
  ASSERT_TRUE(ints.ok()) << ints.status();
  EXPECT_EQ(ints->scalar_type(), at::kInt);
  auto int_to_float = ckpt->GetChecked("ids", {4}, at::kFloat);
  ASSERT_FALSE(int_to_float.ok());
  EXPECT_THAT(int_to_float.status().message(), HasSubstr("tensor ids in " + path));
  auto absent = ckpt->GetChecked("nope", {1}, at::kFloat);
  ASSERT_FALSE(absent.ok());
  EXPECT_EQ(absent.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(absent.status().message(), HasSubstr("nope"));
}

TEST_F(SafetensorsTest, OpenFileReadsAnAdapter) {
  const std::string path = Path("adapter_model.safetensors");
  const std::string a = "base_model.model.model.layers.0.self_attn.q_proj.lora_A.weight";
  const std::string b = "base_model.model.model.layers.0.self_attn.q_proj.lora_B.weight";
  ASSERT_TRUE(
      WriteSafetensors(path, {{a, at::ones({4, 16})}, {b, at::zeros({16, 4})}}, {{"format", "pt"}})
          .ok());
  auto adapter = CheckpointTensors::OpenFile(path);
  ASSERT_TRUE(adapter.ok()) << adapter.status();
  EXPECT_THAT(adapter->names(), ElementsAre(a, b));
  auto lora_b = adapter->GetChecked(b, {16, 4}, at::kFloat);
  ASSERT_TRUE(lora_b.ok()) << lora_b.status();
  EXPECT_EQ(lora_b->sum().item<float>(), 0.0f);
  EXPECT_FALSE(CheckpointTensors::OpenFile(Path("missing.safetensors")).ok());
}

}  // namespace
}  // namespace viper::models
