#include "agent/weights.h"

#include <cstring>

#include "absl/strings/str_cat.h"
#include "common/status_macros.h"

namespace viper::agent {

protocol::WeightSet ExportWeights(const Policy& policy, int64_t version) {
  protocol::WeightSet set;
  set.version = version;
  for (const auto& [name, t] : policy.NamedTrainable()) {
    auto c = t.detach().to(torch::kCPU, torch::kFloat32).contiguous();
    protocol::WeightTensor w;
    w.name = name;
    w.dtype = "F32";
    w.shape = c.sizes().vec();
    w.bytes.assign(static_cast<const char*>(c.data_ptr()), c.numel() * sizeof(float));
    set.tensors.push_back(std::move(w));
  }
  return set;
}

absl::Status ApplyWeights(Policy* policy, const protocol::WeightSet& weights) {
  std::vector<std::pair<std::string, torch::Tensor>> tensors;
  for (const protocol::WeightTensor& w : weights.tensors) {
    if (w.dtype != "F32") return absl::InvalidArgumentError(absl::StrCat("weights: tensor ", w.name, " is ", w.dtype, ", expected F32"));
    int64_t n = 1;
    for (int64_t d : w.shape) n *= d;
    if (static_cast<int64_t>(w.bytes.size()) != n * 4) {
      return absl::InvalidArgumentError(absl::StrCat("weights: tensor ", w.name, " has ", w.bytes.size(), " bytes for ", n, " floats"));
    }
    auto t = torch::empty(w.shape, torch::kFloat32);
    std::memcpy(t.data_ptr(), w.bytes.data(), w.bytes.size());
    tensors.push_back({w.name, std::move(t)});
  }
  return policy->AssignWeights(tensors);
}

}  // namespace viper::agent
