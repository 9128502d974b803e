#include "models/core/device.h"

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"

namespace viper::models {

absl::StatusOr<torch::Device> ParseDevice(const std::string& name) {
  if (name == "cpu") return torch::Device(torch::kCPU);
  if (name == "cuda") return torch::Device(torch::kCUDA);
  int index = -1;
  if (absl::StartsWith(name, "cuda:") && absl::SimpleAtoi(name.substr(5), &index) && index >= 0 &&
      index < 256) {
    return torch::Device(torch::kCUDA, static_cast<c10::DeviceIndex>(index));
  }
  return absl::InvalidArgumentError(
      absl::StrCat("device '", name, "' is not one of: cpu, cuda, cuda:N"));
}

absl::StatusOr<torch::ScalarType> ParseDtype(const std::string& name) {
  if (name == "float32") return torch::kFloat32;
  if (name == "bfloat16") return torch::kBFloat16;
  if (name == "float16") return torch::kFloat16;
  return absl::InvalidArgumentError(
      absl::StrCat("dtype '", name, "' is not one of: float32, bfloat16, float16"));
}

std::string DtypeName(torch::ScalarType dtype) {
  switch (dtype) {
    case torch::kFloat32:
      return "float32";
    case torch::kBFloat16:
      return "bfloat16";
    case torch::kFloat16:
      return "float16";
    default:
      return c10::toString(dtype);
  }
}

absl::Status CheckDeviceAvailable(const torch::Device& device) {
  if (device.is_cpu()) return absl::OkStatus();
#if !VIPER_WITH_CUDA
  return absl::FailedPreconditionError(
      absl::StrCat("device ", device.str(),
                   ": this viper was built without CUDA (VIPER_WITH_CUDA=0; configure "
                   "with the CUDA toolkit installed)"));
#else
  if (!torch::cuda::is_available()) {
    return absl::FailedPreconditionError(
        absl::StrCat("device ", device.str(), ": no CUDA GPU is visible"));
  }
  const int64_t count = static_cast<int64_t>(torch::cuda::device_count());
  if (device.has_index() && device.index() >= count) {
    return absl::FailedPreconditionError(
        absl::StrCat("device ", device.str(), ": only ", count, " CUDA device(s) visible"));
  }
  return absl::OkStatus();
#endif
}

absl::StatusOr<torch::Device> ParseAvailableDevice(const std::string& name) {
  auto device = ParseDevice(name);
  if (!device.ok()) return device.status();
  if (absl::Status s = CheckDeviceAvailable(*device); !s.ok()) return s;
  return *device;
}

}  // namespace viper::models
