// Small whole-file helpers for config and metadata files, and the POSIX building blocks of files
// that must survive a crash (the learner's episode log and checkpoints).
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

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

// Writes all of `data` to `fd` at its file position, retrying interrupted and partial writes.
// Fails with "cannot write <path>" and the errno; `path` only names the file in that message.
absl::Status WriteAll(int fd, absl::string_view data, const std::string& path);
// The same at byte `offset` of the file (pwrite: the file position does not move).
absl::Status WriteAllAt(int fd, absl::string_view data, int64_t offset, const std::string& path);

// Appends all of `text` to `path` (created when missing) or nothing: a write that fails part-way
// (a full disk) is cut back to the old end, so the file never ends in half a line. The error is
// the errno's (ENOSPC: RESOURCE_EXHAUSTED) with "cannot write <path>".
absl::Status AppendWhole(const std::string& path, absl::string_view text);

// Opens `path` read-only (as a folder when `directory`), fsyncs it and closes it: what makes a
// written file durable, or a folder's entries (a file created or renamed in it). Returns 0, or the
// errno of the step that failed; *open_failed (when not null) says whether that was the open.
int SyncPath(const std::string& path, bool directory, bool* open_failed = nullptr);

// Takes an exclusive flock(2) on `fd` without waiting; it holds until the open file is closed.
// Returns 0, or the errno: EWOULDBLOCK when another open file of the same path holds the lock.
int TryLockExclusive(int fd);

// CRC-32C (Castagnoli) of `data`, continuing from `crc` (0 to start).
uint32_t Crc32c(absl::string_view data, uint32_t crc = 0);

}  // namespace viper
