#include "common/file_io.h"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <utility>

#include "absl/strings/str_cat.h"

namespace viper {
namespace {

// write(2) at the file position when `offset` is negative, else pwrite(2) at `offset`.
absl::Status WriteLoop(int fd, absl::string_view data, int64_t offset, const std::string& path) {
  while (!data.empty()) {
    // Linux caps a single write near 2 GiB; loop over large buffers (tensors, WAL batches).
    const size_t size = std::min<size_t>(data.size(), size_t{1} << 30);
    const ssize_t n =
        offset < 0 ? ::write(fd, data.data(), size) : ::pwrite(fd, data.data(), size, offset);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) {
      int err = errno;
      return absl::ErrnoToStatus(err, absl::StrCat("cannot write ", path));
    }
    data.remove_prefix(static_cast<size_t>(n));
    if (offset >= 0) offset += n;
  }
  return absl::OkStatus();
}

std::array<uint32_t, 256> MakeCrcTable() {
  std::array<uint32_t, 256> table{};
  for (uint32_t i = 0; i < 256; ++i) {
    uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c & 1) ? (c >> 1) ^ 0x82F63B78u : c >> 1;
    table[i] = c;
  }
  return table;
}

}  // namespace

absl::StatusOr<std::string> ReadTextFile(const std::string& path) {
  int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    int err = errno;
    return absl::ErrnoToStatus(err, absl::StrCat("cannot open ", path));
  }
  std::string text;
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
    // config.json is a few KB; refuse anything absurd rather than exhaust memory.
    if (text.size() + static_cast<size_t>(n) > (size_t{16} << 20)) {
      ::close(fd);
      return absl::InvalidArgumentError(absl::StrCat(path, " is larger than 16 MiB"));
    }
    text.append(buf, static_cast<size_t>(n));
  }
  ::close(fd);
  return text;
}

AtomicFileWriter::AtomicFileWriter(std::string path) : path_(std::move(path)), tmp_(path_ + ".tmp") {}

AtomicFileWriter::~AtomicFileWriter() {
  if (fd_ >= 0) {
    ::close(fd_);
    ::unlink(tmp_.c_str());
  }
}

absl::Status AtomicFileWriter::Open() {
  fd_ = ::open(tmp_.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd_ < 0) {
    int err = errno;
    return absl::ErrnoToStatus(err, absl::StrCat("cannot create ", tmp_));
  }
  return absl::OkStatus();
}

absl::Status AtomicFileWriter::Write(const void* data, size_t size) {
  if (fd_ < 0) return absl::FailedPreconditionError(absl::StrCat(tmp_, " is not open"));
  return WriteAll(fd_, absl::string_view(static_cast<const char*>(data), size), tmp_);
}

absl::Status AtomicFileWriter::Commit() {
  if (fd_ < 0) return absl::FailedPreconditionError(absl::StrCat(tmp_, " is not open"));
  if (::fsync(fd_) != 0) {
    int err = errno;
    return absl::ErrnoToStatus(err, absl::StrCat("cannot fsync ", tmp_));
  }
  const int fd = fd_;
  fd_ = -1;
  if (::close(fd) != 0) {
    int err = errno;
    ::unlink(tmp_.c_str());
    return absl::ErrnoToStatus(err, absl::StrCat("cannot close ", tmp_));
  }
  if (::rename(tmp_.c_str(), path_.c_str()) != 0) {
    int err = errno;
    ::unlink(tmp_.c_str());
    return absl::ErrnoToStatus(err, absl::StrCat("cannot rename ", tmp_, " to ", path_));
  }
  // Persist the rename itself; failure here leaves a complete file, so it is not an error.
  const size_t slash = path_.rfind('/');
  const std::string dir = slash == std::string::npos ? "." : slash == 0 ? "/" : path_.substr(0, slash);
  SyncPath(dir, /*directory=*/true);
  return absl::OkStatus();
}

absl::Status WriteFileAtomically(const std::string& path, const std::string& contents) {
  AtomicFileWriter file(path);
  if (absl::Status s = file.Open(); !s.ok()) return s;
  if (absl::Status s = file.Write(contents.data(), contents.size()); !s.ok()) return s;
  return file.Commit();
}

absl::Status WriteAll(int fd, absl::string_view data, const std::string& path) {
  return WriteLoop(fd, data, /*offset=*/-1, path);
}

absl::Status WriteAllAt(int fd, absl::string_view data, int64_t offset, const std::string& path) {
  return WriteLoop(fd, data, offset, path);
}

absl::Status AppendWhole(const std::string& path, absl::string_view text) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_CLOEXEC, 0644);
  if (fd < 0) return absl::ErrnoToStatus(errno, absl::StrCat("cannot open ", path));
  const off_t end = ::lseek(fd, 0, SEEK_END);
  absl::Status s = end < 0 ? absl::ErrnoToStatus(errno, absl::StrCat("cannot seek ", path))
                           : WriteAllAt(fd, text, end, path);
  if (!s.ok() && end >= 0 && ::ftruncate(fd, end) != 0) {
    s = absl::DataLossError(absl::StrCat(s.message(), "; and cutting ", path, " back failed: ", strerror(errno)));
  }
  ::close(fd);
  return s;
}

int SyncPath(const std::string& path, bool directory, bool* open_failed) {
  if (open_failed != nullptr) *open_failed = false;
  const int fd = ::open(path.c_str(),
                        directory ? (O_RDONLY | O_DIRECTORY | O_CLOEXEC) : (O_RDONLY | O_CLOEXEC));
  if (fd < 0) {
    if (open_failed != nullptr) *open_failed = true;
    return errno;
  }
  const int err = ::fsync(fd) == 0 ? 0 : errno;
  ::close(fd);
  return err;
}

int TryLockExclusive(int fd) { return ::flock(fd, LOCK_EX | LOCK_NB) == 0 ? 0 : errno; }

uint32_t Crc32c(absl::string_view data, uint32_t crc) {
  static const std::array<uint32_t, 256> kTable = MakeCrcTable();
  crc = ~crc;
  for (char ch : data) crc = kTable[(crc ^ static_cast<unsigned char>(ch)) & 0xff] ^ (crc >> 8);
  return ~crc;
}

}  // namespace viper
