#include "common/parallel_runner.h"

#include <cassert>
#include <exception>

#include "absl/strings/str_cat.h"

namespace viper {

ParallelRunner::ParallelRunner(int n, std::function<void()> init) : n_(n), init_(std::move(init)), errors_(n) {
  assert(n >= 1 && "ParallelRunner needs at least one index");
  for (int i = 1; i < n_; ++i) threads_.emplace_back([this, i] { Loop(i); });
}

ParallelRunner::~ParallelRunner() {
  {
    absl::MutexLock lock(&mu_);
    stop_ = true;
  }
  for (std::thread& t : threads_) t.join();
}

void ParallelRunner::RunOne(const std::function<void(int)>& fn, int index) {
  errors_[index].clear();
  try {
    fn(index);
  } catch (const std::exception& e) {
    errors_[index] = absl::StrCat(e.what(), " (thread ", index, ")");
  } catch (...) {
    errors_[index] = absl::StrCat("unknown exception (thread ", index, ")");
  }
}

absl::Status ParallelRunner::Run(const std::function<void(int)>& fn) {
  {
    absl::MutexLock lock(&mu_);
    assert(job_ == nullptr && "ParallelRunner::Run is not reentrant");
    job_ = &fn;
    running_ = n_ - 1;
    ++generation_;
  }
  RunOne(fn, 0);
  {
    absl::MutexLock lock(&mu_);
    mu_.Await(absl::Condition(+[](int* running) { return *running == 0; }, &running_));
    job_ = nullptr;
  }
  for (const std::string& e : errors_) {
    if (!e.empty()) return absl::InternalError(e);
  }
  return absl::OkStatus();
}

void ParallelRunner::Loop(int index) {
  if (init_) init_();
  int64_t seen = 0;
  while (true) {
    const std::function<void(int)>* job = nullptr;
    {
      absl::MutexLock lock(&mu_);
      auto ready = [&] { return stop_ || generation_ != seen; };
      mu_.Await(absl::Condition(&ready));
      if (stop_) return;
      seen = generation_;
      job = job_;
    }
    RunOne(*job, index);
    absl::MutexLock lock(&mu_);
    --running_;
  }
}

}  // namespace viper
