// Data-parallel plumbing over torch c10d: a TCPStore rendezvous and a process group on Gloo (CPU
// tensors, the default) or NCCL (CUDA tensors; only in builds with VIPER_WITH_CUDA). Sums gradients
// and broadcasts rank 0's batch.
#pragma once

#include <torch/torch.h>

#include <memory>
#include <stdexcept>
#include <string>

#include "absl/status/statusor.h"
#include "config/collective_backend.h"

namespace viper::learner {

using config::CollectiveBackend;
using config::CollectiveBackendName;
using config::ParseCollectiveBackend;

// Whether this build and machine can run `backend` (NCCL needs a CUDA build and a visible GPU).
absl::Status CollectiveBackendAvailable(CollectiveBackend backend);

// The address of this machine's interface that reaches host:port: the source address a UDP
// socket connected there gets (no packet is sent). Each Gloo rank listens on it, so ranks on
// other machines (pods, hosts) reach it; rank 0's name need not resolve to a local address.
absl::StatusOr<std::string> LocalAddressToward(const std::string& host, int port);

// What AllReduceSum throws when the process group breaks mid-run (another rank died or the link
// to it went away): it runs inside the trainer's backward pass, where no Status can be returned.
class CollectiveLostError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

class Collective {
 public:
  // Blocks until all `world_size` ranks have joined (or `timeout_s` passes); rank 0 serves the
  // c10d store on `port`, the others find it at host:port. Gloo ranks listen on the interface
  // GLOO_SOCKET_IFNAME names (as in PyTorch), else on LocalAddressToward(host, port). With NCCL,
  // rank r uses GPU r % device_count.
  static absl::StatusOr<std::unique_ptr<Collective>> Connect(
      const std::string& host, int port, int rank, int world_size, int timeout_s = 120,
      CollectiveBackend backend = CollectiveBackend::kGloo);
  ~Collective();

  int rank() const { return rank_; }
  int world_size() const { return world_size_; }
  CollectiveBackend backend() const { return backend_; }
  // The device the backend reduces on; tensors elsewhere are copied there and back.
  torch::Device device() const { return device_; }
  // Throws CollectiveLostError when another rank is gone.
  void AllReduceSum(torch::Tensor& t);
  // Rank 0's `bytes` on every rank; UNAVAILABLE when another rank is gone.
  absl::StatusOr<std::string> BroadcastBytes(const std::string& bytes);
  // Why the group broke: names this rank, rank 0's store and what the backend said.
  std::string LostMessage(const std::exception& e) const;

 private:
  Collective() = default;
  struct Impl;
  std::unique_ptr<Impl> impl_;
  int rank_ = 0, world_size_ = 1;
  std::string store_address_;
  CollectiveBackend backend_ = CollectiveBackend::kGloo;
  torch::Device device_ = torch::kCPU;
};

}  // namespace viper::learner
