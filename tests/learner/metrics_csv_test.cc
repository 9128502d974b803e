#include "learner/metrics_csv.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "common/file_io.h"

namespace viper::learner {
namespace {
namespace fs = std::filesystem;

class MetricsCsvTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = absl::StrCat(::testing::TempDir(), "/viper_metrics_csv_",
                        ::testing::UnitTest::GetInstance()->current_test_info()->name(), "_",
                        getpid());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    path_ = dir_ + "/metrics.csv";
  }
  void TearDown() override { fs::remove_all(dir_); }
  void Write(const std::string& text) { ASSERT_TRUE(WriteFileAtomically(path_, text).ok()); }
  std::string Read(const std::string& p) { return *ReadTextFile(p); }

  std::string dir_, path_;
};

TEST_F(MetricsCsvTest, NewFileGetsTheHeaderOnce) {
  std::string note;
  {
    auto csv = OpenMetricsCsv(path_, "a,b,c", &note);
    ASSERT_TRUE(csv.ok()) << csv.status();
    *csv << "1,2,3\n";
  }
  EXPECT_TRUE(note.empty());
  {
    auto csv = OpenMetricsCsv(path_, "a,b,c", &note);  // a resume with the same columns
    ASSERT_TRUE(csv.ok()) << csv.status();
    *csv << "4,5,6\n";
  }
  EXPECT_TRUE(note.empty()) << note;
  EXPECT_EQ(Read(path_), "a,b,c\n1,2,3\n4,5,6\n");
}

TEST_F(MetricsCsvTest, OlderTableWithFewerColumnsIsWidenedInPlace) {
  Write("a,b\n1,2\n3,4\n");
  std::string note;
  {
    auto csv = OpenMetricsCsv(path_, "a,b,c", &note);
    ASSERT_TRUE(csv.ok()) << csv.status();
    *csv << "5,6,7\n";
  }
  EXPECT_EQ(Read(path_), "a,b,c\n1,2,\n3,4,\n5,6,7\n");
  EXPECT_NE(note.find("2 columns, now 3"), std::string::npos) << note;
}

TEST_F(MetricsCsvTest, UnknownHeaderIsKeptAsideNotOverwritten) {
  Write("x,y\n9,9\n");
  Write("x,y\n9,9\n");
  std::string note;
  {
    auto csv = OpenMetricsCsv(path_, "a,b,c", &note);
    ASSERT_TRUE(csv.ok()) << csv.status();
    *csv << "1,2,3\n";
  }
  EXPECT_EQ(Read(path_ + ".1.old"), "x,y\n9,9\n");
  EXPECT_EQ(Read(path_), "a,b,c\n1,2,3\n");
  EXPECT_NE(note.find(".1.old"), std::string::npos) << note;
  // A second mismatch does not overwrite the first file kept aside.
  Write("p,q\n8,8\n");
  ASSERT_TRUE(OpenMetricsCsv(path_, "a,b,c", &note).ok());
  EXPECT_EQ(Read(path_ + ".1.old"), "x,y\n9,9\n");
  EXPECT_EQ(Read(path_ + ".2.old"), "p,q\n8,8\n");
}

TEST_F(MetricsCsvTest, UnwritableFolderIsAnError) {
  auto csv = OpenMetricsCsv(dir_ + "/missing/metrics.csv", "a", nullptr);
  EXPECT_FALSE(csv.ok());
}

}  // namespace
}  // namespace viper::learner
