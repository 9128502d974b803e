#include "supervisor/process.h"

#include <fcntl.h>
#include <unistd.h>

namespace viper::supervisor {

pid_t SpawnSelf(const std::vector<std::string>& argv, const std::string& output_path) {
  const pid_t pid = fork();
  if (pid != 0) return pid;
  setpgid(0, 0);
  const int fd = ::open(output_path.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
  if (fd >= 0) {
    dup2(fd, 1);
    dup2(fd, 2);
  }
  std::vector<char*> args;
  for (const auto& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  execv("/proc/self/exe", args.data());
  _exit(127);
}

}  // namespace viper::supervisor
