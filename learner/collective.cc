#include "learner/collective.h"

#include <netdb.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cstdlib>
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

absl::StatusOr<std::string> LocalAddressToward(const std::string& host, int port) {
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_DGRAM;
  addrinfo* found = nullptr;
  const std::string service = std::to_string(port);
  if (int e = getaddrinfo(host.c_str(), service.c_str(), &hints, &found); e != 0) {
    return absl::UnavailableError(
        absl::StrCat("cannot resolve '", host, "' (rank 0's host): ", gai_strerror(e)));
  }
  std::string error = "no address";
  for (addrinfo* a = found; a != nullptr; a = a->ai_next) {
    const int fd = socket(a->ai_family, SOCK_DGRAM, 0);
    if (fd < 0) continue;
    sockaddr_storage local{};
    socklen_t length = sizeof(local);
    char text[NI_MAXHOST] = {};
    const bool ok = connect(fd, a->ai_addr, a->ai_addrlen) == 0 &&
                    getsockname(fd, reinterpret_cast<sockaddr*>(&local), &length) == 0 &&
                    getnameinfo(reinterpret_cast<sockaddr*>(&local), length, text, sizeof(text),
                                nullptr, 0, NI_NUMERICHOST) == 0;
    if (!ok) error = std::strerror(errno);
    close(fd);
    if (ok) {
      freeaddrinfo(found);
      return std::string(text);
    }
  }
  freeaddrinfo(found);
  return absl::UnavailableError(
      absl::StrCat("no route from this machine to '", host, "' (rank 0's host): ", error));
}

struct Collective::Impl {
  c10::intrusive_ptr<c10d::Store> store;
  c10::intrusive_ptr<c10d::Backend> group;
};

Collective::~Collective() = default;

namespace {

// The device this rank's Gloo pairs listen on (see Collective::Connect).
absl::StatusOr<std::shared_ptr<::gloo::transport::Device>> MakeGlooDevice(
    const std::string& store_host, int store_port) {
  if (const char* ifname = std::getenv("GLOO_SOCKET_IFNAME");
      ifname != nullptr && *ifname != '\0') {
    return c10d::ProcessGroupGloo::createDeviceForInterface(ifname);
  }
  absl::StatusOr<std::string> local = LocalAddressToward(store_host, store_port);
  if (!local.ok()) return local.status();
  return c10d::ProcessGroupGloo::createDeviceForHostname(*local);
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
  c->store_address_ = absl::StrCat(host, ":", port);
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
      absl::StatusOr<std::shared_ptr<::gloo::transport::Device>> device =
          MakeGlooDevice(host, port);
      if (!device.ok()) {
        return absl::UnavailableError(absl::StrCat("c10d gloo rank ", rank, " of ", world_size,
                                                   ": ", device.status().message()));
      }
      auto options = c10d::ProcessGroupGloo::Options::create(timeout);
      options->devices.push_back(*device);
      c->impl_->group =
          c10::make_intrusive<c10d::ProcessGroupGloo>(c->impl_->store, rank, world_size, options);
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

std::string Collective::LostMessage(const std::exception& e) const {
  return absl::StrCat("learner rank ", rank_, " of ", world_size_, ": lost the other ranks (",
                      CollectiveBackendName(backend_), "; rank 0's store at ", store_address_,
                      "; did a rank stop?): ", e.what());
}

void Collective::AllReduceSum(torch::Tensor& t) {
  try {
    const bool moved = t.device() != device_;
    std::vector<torch::Tensor> ts{moved ? t.to(device_) : t};
    impl_->group->allreduce(ts)->wait();
    if (moved) t.copy_(ts[0]);
  } catch (const std::exception& e) {
    throw CollectiveLostError(LostMessage(e));
  }
}

absl::StatusOr<std::string> Collective::BroadcastBytes(const std::string& bytes) {
  try {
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
  } catch (const std::exception& e) {
    return absl::UnavailableError(LostMessage(e));
  }
}

}  // namespace viper::learner
