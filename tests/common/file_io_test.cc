#include "common/file_io.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>

#include "absl/strings/str_cat.h"

namespace viper {
namespace {

namespace fs = std::filesystem;
using ::testing::HasSubstr;

class FileIoTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = (fs::temp_directory_path() / absl::StrCat("viper_file_io_test_", ::getpid())).string();
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string dir_;
};

TEST_F(FileIoTest, WriteThenReadBack) {
  const std::string path = dir_ + "/a.json";
  ASSERT_TRUE(WriteFileAtomically(path, "{\"x\": 1}").ok());
  auto text = ReadTextFile(path);
  ASSERT_TRUE(text.ok());
  EXPECT_EQ(*text, "{\"x\": 1}");
  ASSERT_TRUE(WriteFileAtomically(path, "second").ok());
  EXPECT_EQ(*ReadTextFile(path), "second");
  EXPECT_FALSE(fs::exists(path + ".tmp"));
}

TEST_F(FileIoTest, StreamingWriterReplacesOnlyOnCommit) {
  const std::string path = dir_ + "/big.bin";
  ASSERT_TRUE(WriteFileAtomically(path, "old").ok());
  {
    AtomicFileWriter w(path);
    ASSERT_TRUE(w.Open().ok());
    ASSERT_TRUE(w.Write("new ", 4).ok());
    EXPECT_TRUE(fs::exists(path + ".tmp"));
    EXPECT_EQ(*ReadTextFile(path), "old");  // not committed: readers still see the old file
  }
  EXPECT_EQ(*ReadTextFile(path), "old");
  EXPECT_FALSE(fs::exists(path + ".tmp"));  // abandoned writes leave nothing behind
  AtomicFileWriter w(path);
  ASSERT_TRUE(w.Open().ok());
  ASSERT_TRUE(w.Write("new ", 4).ok());
  ASSERT_TRUE(w.Write("data", 4).ok());
  ASSERT_TRUE(w.Commit().ok());
  EXPECT_EQ(*ReadTextFile(path), "new data");
  EXPECT_FALSE(w.Write("x", 1).ok());  // committed: closed
}

TEST_F(FileIoTest, ErrorsNameThePath) {
  const std::string path = dir_ + "/missing/dir/f.txt";
  absl::Status s = WriteFileAtomically(path, "x");
  ASSERT_FALSE(s.ok());
  EXPECT_THAT(std::string(s.message()), HasSubstr(path + ".tmp"));
  auto r = ReadTextFile(dir_ + "/nope.txt");
  ASSERT_FALSE(r.ok());
  EXPECT_THAT(std::string(r.status().message()), HasSubstr("nope.txt"));
  AtomicFileWriter unopened(dir_ + "/u.txt");
  EXPECT_FALSE(unopened.Write("x", 1).ok());
  EXPECT_FALSE(unopened.Commit().ok());
}

}  // namespace
}  // namespace viper
