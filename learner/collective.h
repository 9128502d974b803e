// Data-parallel plumbing over torch c10d: a TCPStore rendezvous and a process group on Gloo (CPU
// tensors, the default) or NCCL (CUDA tensors; only in builds with VIPER_WITH_CUDA). Sums gradients
// and broadcasts rank 0's batch.
#pragma once

#include <torch/torch.h>

#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "config/collective_backend.h"

namespace viper::learner {

using config::CollectiveBackend;
using config::CollectiveBackendName;
using config::ParseCollectiveBackend;

// Whether this build and machine can run `backend` (NCCL needs a CUDA build and a visible GPU).
absl::Status CollectiveBackendAvailable(CollectiveBackend backend);

class Collective {
 public:
  // Blocks until all `world_size` ranks have joined (or `timeout_s` passes). With NCCL, rank r
  // uses GPU r % device_count.
  static absl::StatusOr<std::unique_ptr<Collective>> Connect(
      const std::string& host, int port, int rank, int world_size, int timeout_s = 120,
      CollectiveBackend backend = CollectiveBackend::kGloo);
  ~Collective();

  int rank() const { return rank_; }
  int world_size() const { return world_size_; }
  CollectiveBackend backend() const { return backend_; }
  // The device the backend reduces on; tensors elsewhere are copied there and back.
  torch::Device device() const { return device_; }
  void AllReduceSum(torch::Tensor& t);
  // Rank 0's `bytes` on every rank.
  std::string BroadcastBytes(const std::string& bytes);

 private:
  Collective() = default;
  struct Impl;
  std::unique_ptr<Impl> impl_;
  int rank_ = 0, world_size_ = 1;
  CollectiveBackend backend_ = CollectiveBackend::kGloo;
  torch::Device device_ = torch::kCPU;
};

}  // namespace viper::learner
