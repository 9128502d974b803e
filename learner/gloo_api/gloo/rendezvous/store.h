// Declarations for ProcessGroupGloo.hpp only; see learner/gloo_api/README.md.
#pragma once

#include <chrono>
#include <cstdint>
#include <string>
#include <vector>

// The wheel's Gloo has the extended store API; ProcessGroupGloo.hpp overrides it under this macro.
#define GLOO_STORE_HAS_STORE_V2 1

namespace gloo::rendezvous {

// The key-value interface c10d's GlooStore adapter overrides. All pure here: no vtable or body of
// this class is emitted by our code, which never creates a GlooStore.
class Store {
 public:
  virtual ~Store() = default;
  virtual void set(const std::string& key, const std::vector<char>& data) = 0;
  virtual std::vector<char> get(const std::string& key) = 0;
  virtual void wait(const std::vector<std::string>& keys) = 0;
  virtual void wait(const std::vector<std::string>& keys,
                    const std::chrono::milliseconds& timeout) = 0;
  virtual bool has_v2_support() = 0;
  virtual std::vector<std::vector<char>> multi_get(const std::vector<std::string>& keys) = 0;
  virtual void multi_set(const std::vector<std::string>& keys,
                         const std::vector<std::vector<char>>& values) = 0;
  virtual void append(const std::string& key, const std::vector<char>& data) = 0;
  virtual int64_t add(const std::string& key, int64_t value) = 0;
};

}  // namespace gloo::rendezvous
