#include "learner/collective.h"

#include <cstring>
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include "absl/strings/str_cat.h"

#if VIPER_WITH_CUDA
#include "learner/collective_nccl.h"
#endif

namespace viper::learner {

absl::Status CollectiveBackendAvailable(CollectiveBackend backend) {
  if (backend == CollectiveBackend::kGloo) return absl::OkStatus();
#if VIPER_WITH_CUDA
  if (!torch::cuda::is_available()) {
    return absl::FailedPreconditionError("backend nccl needs a CUDA GPU, and none is visible");
  }
  return absl::OkStatus();
#else
  return absl::FailedPreconditionError(
      "backend nccl needs a CUDA build of viper (this one was configured without the CUDA "
      "toolkit: VIPER_WITH_CUDA=0)");
#endif
}

struct Collective::Impl {
  c10::intrusive_ptr<c10d::Store> store;
  c10::intrusive_ptr<c10d::Backend> group;
};

Collective::~Collective() = default;

namespace {

c10::intrusive_ptr<c10d::Backend> MakeGlooBackend(const c10::intrusive_ptr<c10d::Store>& store,
                                                  const std::string& host, int rank, int world_size,
                                                  std::chrono::milliseconds timeout) {
  auto options = c10d::ProcessGroupGloo::Options::create(timeout);
  options->devices.push_back(c10d::ProcessGroupGloo::createDeviceForHostname(host));
  return c10::make_intrusive<c10d::ProcessGroupGloo>(store, rank, world_size, options);
}

}  // namespace

absl::StatusOr<std::unique_ptr<Collective>> Collective::Connect(const std::string& host, int port,
                                                                int rank, int world_size,
                                                                int timeout_s,
                                                                CollectiveBackend backend) {
  if (rank < 0 || rank >= world_size) {
    return absl::InvalidArgumentError(absl::StrCat("rank ", rank, " outside 0..", world_size - 1));
  }
  if (absl::Status s = CollectiveBackendAvailable(backend); !s.ok()) return s;
  std::unique_ptr<Collective> c(new Collective());
  c->rank_ = rank;
  c->world_size_ = world_size;
  c->backend_ = backend;
  c->impl_ = std::make_unique<Impl>();
  const std::chrono::milliseconds timeout = std::chrono::seconds(timeout_s);
  try {
    c10d::TCPStoreOptions so;
    so.port = static_cast<uint16_t>(port);
    so.isServer = rank == 0;
    so.numWorkers = world_size;
    so.waitWorkers = true;
    so.timeout = timeout;
    c->impl_->store = c10::make_intrusive<c10d::TCPStore>(host, so);
    if (backend == CollectiveBackend::kGloo) {
      c->impl_->group = MakeGlooBackend(c->impl_->store, host, rank, world_size, timeout);
    } else {
#if VIPER_WITH_CUDA
      const int device_index = rank % static_cast<int>(torch::cuda::device_count());
      c->device_ = torch::Device(torch::kCUDA, static_cast<c10::DeviceIndex>(device_index));
      c->impl_->group = MakeNcclBackend(c->impl_->store, rank, world_size, device_index, timeout);
#endif
    }
  } catch (const std::exception& e) {
    return absl::UnavailableError(absl::StrCat("c10d ", CollectiveBackendName(backend),
                                               " rendezvous at ", host, ":", port, " (rank ", rank,
                                               " of ", world_size, ") failed: ", e.what()));
  }
  return c;
}

void Collective::AllReduceSum(torch::Tensor& t) {
  const bool moved = t.device() != device_;
  std::vector<torch::Tensor> ts{moved ? t.to(device_) : t};
  impl_->group->allreduce(ts)->wait();
  if (moved) t.copy_(ts[0]);
}

std::string Collective::BroadcastBytes(const std::string& bytes) {
  auto size = torch::tensor({static_cast<int64_t>(bytes.size())}, torch::kInt64);
  std::vector<torch::Tensor> s{size.to(device_)};
  impl_->group->broadcast(s)->wait();
  const int64_t n = s[0].cpu().item<int64_t>();
  auto data = torch::empty({std::max<int64_t>(n, 1)}, torch::kUInt8);
  if (rank_ == 0 && n > 0) std::memcpy(data.data_ptr(), bytes.data(), n);
  std::vector<torch::Tensor> d{data.to(device_)};
  impl_->group->broadcast(d)->wait();
  data = d[0].cpu().contiguous();
  return std::string(static_cast<const char*>(data.data_ptr()), n);
}

}  // namespace viper::learner
