// Device and dtype names as configs and flags spell them ("cpu", "cuda", "cuda:1"; "float32",
// "bfloat16", "float16"), parsed once for every command.
#pragma once

#include <torch/torch.h>

#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace viper::models {

// "cpu", "cuda" or "cuda:N"; anything else is InvalidArgument naming the value.
absl::StatusOr<torch::Device> ParseDevice(const std::string& name);
// "float32", "bfloat16" or "float16".
absl::StatusOr<torch::ScalarType> ParseDtype(const std::string& name);
std::string DtypeName(torch::ScalarType dtype);

// FailedPrecondition when `device` cannot be used here: a CUDA device in a build without CUDA
// (VIPER_WITH_CUDA=0), no visible GPU, or an index past the last GPU.
absl::Status CheckDeviceAvailable(const torch::Device& device);

// ParseDevice, then CheckDeviceAvailable: the device a command is about to use.
absl::StatusOr<torch::Device> ParseAvailableDevice(const std::string& name);

}  // namespace viper::models
