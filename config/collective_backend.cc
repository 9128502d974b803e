#include "config/collective_backend.h"

#include "absl/strings/str_cat.h"

namespace viper::config {

absl::StatusOr<CollectiveBackend> ParseCollectiveBackend(const std::string& name) {
  if (name == "gloo") return CollectiveBackend::kGloo;
  if (name == "nccl") return CollectiveBackend::kNccl;
  return absl::InvalidArgumentError(
      absl::StrCat("collective backend '", name, "' is not one of: gloo, nccl"));
}

const char* CollectiveBackendName(CollectiveBackend backend) {
  return backend == CollectiveBackend::kNccl ? "nccl" : "gloo";
}

}  // namespace viper::config
