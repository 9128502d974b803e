// Declarations for ProcessGroupGloo.hpp only; see learner/gloo_api/README.md.
#pragma once

namespace gloo::transport {
// Held only through smart pointers by c10d; defined inside libtorch_cpu.
class Device;
class UnboundBuffer;
}  // namespace gloo::transport
