// Small whole-file helpers for config and metadata files.
#pragma once

#include <cstddef>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace viper {

// The whole file (at most 16 MiB, which every config file is far below); errors name the path.
absl::StatusOr<std::string> ReadTextFile(const std::string& path);
// Writes `contents` to path.tmp, fsyncs, renames over `path`: readers never see half a file.
absl::Status WriteFileAtomically(const std::string& path, const std::string& contents);

// The streaming form, for files too large to build in memory (safetensors): Open, Write any
// number of times, Commit (fsync, rename over the path, fsync the folder). Destroyed without a
// successful Commit, it removes the temporary file and leaves `path` as it was.
class AtomicFileWriter {
 public:
  explicit AtomicFileWriter(std::string path);
  ~AtomicFileWriter();
  AtomicFileWriter(const AtomicFileWriter&) = delete;
  AtomicFileWriter& operator=(const AtomicFileWriter&) = delete;

  absl::Status Open();
  absl::Status Write(const void* data, size_t size);
  absl::Status Commit();

 private:
  std::string path_;
  std::string tmp_;
  int fd_ = -1;
};

}  // namespace viper
