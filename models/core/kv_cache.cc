#include "models/core/kv_cache.h"

namespace viper::models {

void KVCache::Append(const KVCache& step) {
  if (layers.empty()) {
    *this = step;
    return;
  }
  TORCH_CHECK(layers.size() == step.layers.size(), "KVCache::Append: layer count differs");
  for (size_t i = 0; i < layers.size(); ++i) {
    layers[i].k = torch::cat({layers[i].k, step.layers[i].k}, 2);
    layers[i].v = torch::cat({layers[i].v, step.layers[i].v}, 2);
  }
  positions = torch::cat({positions, step.positions}, 1);
  valid = torch::cat({valid, step.valid}, 1);
}

}  // namespace viper::models
