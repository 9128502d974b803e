#include "learner/collective.h"

#include <cstring>

#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>

#include "absl/strings/str_cat.h"

namespace viper::learner {

struct Collective::Impl {
  c10::intrusive_ptr<c10d::Store> store;
  c10::intrusive_ptr<c10d::ProcessGroupGloo> group;
};

Collective::~Collective() = default;

absl::StatusOr<std::unique_ptr<Collective>> Collective::Connect(const std::string& host, int port, int rank,
                                                                int world_size, int timeout_s) {
  if (rank < 0 || rank >= world_size) {
    return absl::InvalidArgumentError(absl::StrCat("rank ", rank, " outside 0..", world_size - 1));
  }
  std::unique_ptr<Collective> c(new Collective());
  c->rank_ = rank;
  c->world_size_ = world_size;
  c->impl_ = std::make_unique<Impl>();
  try {
    c10d::TCPStoreOptions so;
    so.port = static_cast<uint16_t>(port);
    so.isServer = rank == 0;
    so.numWorkers = world_size;
    so.waitWorkers = true;
    so.timeout = std::chrono::seconds(timeout_s);
    c->impl_->store = c10::make_intrusive<c10d::TCPStore>(host, so);
    auto go = c10d::ProcessGroupGloo::Options::create();
    go->timeout = std::chrono::seconds(timeout_s);
    go->devices.push_back(c10d::ProcessGroupGloo::createDeviceForHostname(host));
    c->impl_->group = c10::make_intrusive<c10d::ProcessGroupGloo>(c->impl_->store, rank, world_size, go);
  } catch (const std::exception& e) {
    return absl::UnavailableError(absl::StrCat("c10d rendezvous at ", host, ":", port, " (rank ", rank, " of ",
                                               world_size, ") failed: ", e.what()));
  }
  return c;
}

void Collective::AllReduceSum(torch::Tensor& t) {
  std::vector<torch::Tensor> ts{t};
  impl_->group->allreduce(ts)->wait();
}

std::string Collective::BroadcastBytes(const std::string& bytes) {
  auto size = torch::tensor({static_cast<int64_t>(bytes.size())}, torch::kInt64);
  std::vector<torch::Tensor> s{size};
  impl_->group->broadcast(s)->wait();
  const int64_t n = size.item<int64_t>();
  auto data = torch::empty({std::max<int64_t>(n, 1)}, torch::kUInt8);
  if (rank_ == 0 && n > 0) std::memcpy(data.data_ptr(), bytes.data(), n);
  std::vector<torch::Tensor> d{data};
  impl_->group->broadcast(d)->wait();
  return std::string(static_cast<const char*>(data.data_ptr()), n);
}

}  // namespace viper::learner
