// Data-parallel plumbing over torch c10d: a TCPStore rendezvous and a Gloo process group (NCCL
// would take its place in a CUDA build). Sums gradients and broadcasts rank 0's batch.
#pragma once

#include <memory>
#include <string>

#include <torch/torch.h>

#include "absl/status/statusor.h"

namespace viper::learner {

class Collective {
 public:
  // Blocks until all `world_size` ranks have joined (or `timeout_s` passes).
  static absl::StatusOr<std::unique_ptr<Collective>> Connect(const std::string& host, int port, int rank,
                                                             int world_size, int timeout_s = 120);
  ~Collective();

  int rank() const { return rank_; }
  int world_size() const { return world_size_; }
  void AllReduceSum(torch::Tensor& t);
  // Rank 0's `bytes` on every rank.
  std::string BroadcastBytes(const std::string& bytes);

 private:
  Collective() = default;
  struct Impl;
  std::unique_ptr<Impl> impl_;
  int rank_ = 0, world_size_ = 1;
};

}  // namespace viper::learner
