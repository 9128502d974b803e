// What the hf-reference tests share: where the reference folders are, and JSON <-> tensors.
#pragma once

#include <torch/torch.h>

#include <cstdlib>
#include <functional>
#include <string>
#include <vector>

#include "nlohmann/json.hpp"

namespace viper::models::hf_reference {

inline std::string SourceDir() {
  const char* dir = std::getenv("VIPER_SOURCE_DIR");
  return dir != nullptr ? dir : ".";
}

// $VIPER_HF_REFERENCE, default <source>/build/hf_reference (scripts/test.sh writes it there).
inline std::string ReferenceDir() {
  const char* dir = std::getenv("VIPER_HF_REFERENCE");
  return dir != nullptr ? dir : SourceDir() + "/build/hf_reference";
}

// A nested JSON array of numbers as a float64 tensor of its shape.
inline torch::Tensor ToTensor(const nlohmann::json& nested) {
  std::vector<double> flat;
  std::vector<int64_t> shape;
  const nlohmann::json* level = &nested;
  while (level->is_array()) {
    shape.push_back(static_cast<int64_t>(level->size()));
    if (level->empty()) break;
    level = &(*level)[0];
  }
  std::function<void(const nlohmann::json&)> walk = [&](const nlohmann::json& j) {
    if (j.is_array()) {
      for (const nlohmann::json& e : j) walk(e);
    } else {
      flat.push_back(j.get<double>());
    }
  };
  walk(nested);
  return torch::tensor(flat, torch::kFloat64).reshape(shape);
}

inline double MaxAbsDiff(const torch::Tensor& a, const torch::Tensor& b) {
  return (a.to(torch::kCPU, torch::kFloat64) - b.to(torch::kCPU, torch::kFloat64))
      .abs()
      .max()
      .item<double>();
}

}  // namespace viper::models::hf_reference
