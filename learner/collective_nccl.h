// c10d's NCCL backend, kept in its own translation unit: only CUDA builds compile it (it needs the
// CUDA and NCCL headers), and the rest of the learner never includes CUDA headers.
#pragma once

#include <chrono>
#include <torch/csrc/distributed/c10d/Backend.hpp>
#include <torch/csrc/distributed/c10d/Store.hpp>

namespace viper::learner {

// Binds the calling thread to `device_index` and makes a ProcessGroupNCCL over `store`.
// Throws (c10::Error) as c10d does; Collective::Connect turns that into a Status.
c10::intrusive_ptr<c10d::Backend> MakeNcclBackend(const c10::intrusive_ptr<c10d::Store>& store,
                                                  int rank, int world_size, int device_index,
                                                  std::chrono::milliseconds timeout);

}  // namespace viper::learner
