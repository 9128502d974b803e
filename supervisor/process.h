// Starting this binary again as a child process: how `viper cluster` runs its services.
#pragma once

#include <sys/types.h>

#include <string>
#include <vector>

namespace viper::supervisor {

// Starts this binary (/proc/self/exe) with `argv` in its own process group (Ctrl-C reaches the
// parent only, which stops its children in order), stdout and stderr appended to `output_path`.
// Returns the child's pid, or -1 when fork failed.
pid_t SpawnSelf(const std::vector<std::string>& argv, const std::string& output_path);

}  // namespace viper::supervisor
