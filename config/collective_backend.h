// The c10d backend of the learner ranks (`learner.backend`): a name in the run config, an enum
// in the learner. Torch-free, so that the config validates it without the training code.
#pragma once

#include <string>

#include "absl/status/statusor.h"

namespace viper::config {

enum class CollectiveBackend { kGloo, kNccl };

// "gloo" or "nccl"; anything else is an InvalidArgument naming the value.
absl::StatusOr<CollectiveBackend> ParseCollectiveBackend(const std::string& name);
const char* CollectiveBackendName(CollectiveBackend backend);

}  // namespace viper::config
