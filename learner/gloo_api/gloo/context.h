// Declarations for ProcessGroupGloo.hpp only; see learner/gloo_api/README.md.
#pragma once

#include <chrono>

namespace gloo {

// Defined inside libtorch_cpu; c10d holds it only through std::shared_ptr (whose control block the
// library creates). The one member named here appears in an inline override of
// ProcessGroupGloo::setTimeout that this project never calls directly (the vtable and its copy of
// that function are the library's), so it is declared, never defined or called.
class Context {
 public:
  void setTimeout(std::chrono::milliseconds timeout);
};

}  // namespace gloo
