// A LoRA version the size of Mistral-7B's (r on q, k, v, o of 32 layers: 27.3M parameters at
// r 32, float32), for the broadcast benchmarks. Tensor names follow PEFT; the values are a
// constant per version (the benchmarks time bytes, not numbers).
#pragma once

#include <cstdint>

#include "protocol/episode.h"

namespace viper::bench {

protocol::WeightSet Mistral7bLora(int64_t version, int r = 32);

}  // namespace viper::bench
