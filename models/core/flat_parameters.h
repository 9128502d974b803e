// Parameters gathered into one contiguous buffer per optimiser group. Each parameter becomes a
// view of the buffer, so an elementwise optimiser (AdamW) given the buffer does its update in a
// few large ops instead of about ten small ones per tensor, with the same result. For the tiny
// captioner (~200 tensors) that was 8-9 ms of a ~120 ms step.
#pragma once

#include <vector>

#include <torch/torch.h>

namespace viper::models {

class FlatParameters {
 public:
  // Moves the parameters' values into one float buffer, in order, and makes each parameter a view
  // of its slice (the module that owns it keeps working on the same tensor). A tensor listed twice
  // (tied weights) gets one slice. All must be float32 on one device.
  explicit FlatParameters(const std::vector<torch::Tensor>& params);

  // [total]: what the optimiser updates; give it this buffer instead of params().
  const torch::Tensor& buffer() const { return buffer_; }
  const std::vector<torch::Tensor>& params() const { return params_; }
  int64_t numel() const { return buffer_.numel(); }

  // Gradients for params(), in that order (undefined: the parameter was unused, zero), written
  // into `out` laid out like buffer() ([numel()] float32, reused across steps).
  void FlattenInto(const std::vector<torch::Tensor>& grads, torch::Tensor& out) const;

 private:
  torch::Tensor buffer_;
  std::vector<torch::Tensor> params_;
};

}  // namespace viper::models
