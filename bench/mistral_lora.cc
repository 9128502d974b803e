#include "bench/mistral_lora.h"

#include <string>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"

namespace viper::bench {

// Mistral-7B: 32 layers, hidden 4096, 8 KV heads of 128 -> k/v project to 1024.
protocol::WeightSet Mistral7bLora(int64_t version, int r) {
  protocol::WeightSet set;
  set.version = version;
  auto add = [&](const std::string& name, int64_t rows, int64_t cols) {
    protocol::WeightTensor t;
    t.name = name;
    t.dtype = "F32";
    t.shape = {rows, cols};
    t.bytes.assign(static_cast<size_t>(rows * cols * 4), static_cast<char>(version & 0x7f));
    set.tensors.push_back(std::move(t));
  };
  for (int l = 0; l < 32; ++l) {
    for (const auto& [proj, out] : std::vector<std::pair<std::string, int64_t>>{
             {"q_proj", 4096}, {"k_proj", 1024}, {"v_proj", 1024}, {"o_proj", 4096}}) {
      const std::string base = absl::StrCat("base_model.model.model.layers.", l, ".self_attn.", proj);
      add(base + ".lora_A.weight", r, 4096);
      add(base + ".lora_B.weight", out, r);
    }
  }
  return set;
}

}  // namespace viper::bench
