#include "common/file_io.h"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <utility>

#include "absl/strings/str_cat.h"

namespace viper {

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
  const char* p = static_cast<const char*>(data);
  while (size > 0) {
    // Linux caps a single write near 2 GiB; loop over large tensors.
    ssize_t n = ::write(fd_, p, std::min<size_t>(size, size_t{1} << 30));
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) {
      int err = errno;
      return absl::ErrnoToStatus(err, absl::StrCat("cannot write ", tmp_));
    }
    p += n;
    size -= static_cast<size_t>(n);
  }
  return absl::OkStatus();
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
  const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    ::fsync(dfd);
    ::close(dfd);
  }
  return absl::OkStatus();
}

absl::Status WriteFileAtomically(const std::string& path, const std::string& contents) {
  AtomicFileWriter file(path);
  if (absl::Status s = file.Open(); !s.ok()) return s;
  if (absl::Status s = file.Write(contents.data(), contents.size()); !s.ok()) return s;
  return file.Commit();
}

}  // namespace viper
