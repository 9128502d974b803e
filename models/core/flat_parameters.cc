#include "models/core/flat_parameters.h"

#include <set>

namespace viper::models {

FlatParameters::FlatParameters(const std::vector<torch::Tensor>& params) {
  std::set<const void*> seen;
  int64_t total = 0;
  for (const torch::Tensor& p : params) {
    TORCH_CHECK(p.defined(), "FlatParameters: undefined parameter");
    if (!seen.insert(p.unsafeGetTensorImpl()).second) continue;
    TORCH_CHECK(p.scalar_type() == torch::kFloat32, "FlatParameters: expected float32, got ", p.scalar_type());
    TORCH_CHECK(params_.empty() || p.device() == params_.front().device(), "FlatParameters: parameters on ",
                params_.front().device(), " and ", p.device());
    params_.push_back(p);
    total += p.numel();
  }
  const auto device = params_.empty() ? torch::Device(torch::kCPU) : params_.front().device();
  buffer_ = torch::empty({total}, torch::TensorOptions().dtype(torch::kFloat32).device(device));
  torch::NoGradGuard no_grad;
  int64_t offset = 0;
  for (torch::Tensor& p : params_) {
    auto slice = buffer_.narrow(0, offset, p.numel());
    slice.copy_(p.reshape(-1));
    // set_data keeps the parameter's identity (and autograd leaf status): only its storage moves.
    p.set_data(slice.view(p.sizes()));
    offset += p.numel();
  }
}

void FlatParameters::FlattenInto(const std::vector<torch::Tensor>& grads, torch::Tensor& out) const {
  TORCH_CHECK(grads.size() == params_.size(), "FlatParameters: ", grads.size(), " gradients for ", params_.size(),
              " parameters");
  TORCH_CHECK(out.dim() == 1 && out.numel() == numel() && out.scalar_type() == torch::kFloat32,
              "FlatParameters: output ", out.sizes(), " ", out.scalar_type(), " for ", numel(), " float32 values");
  std::vector<torch::Tensor> pieces;
  pieces.reserve(grads.size());
  for (size_t i = 0; i < grads.size(); ++i) {
    const torch::Tensor& g = grads[i];
    if (!g.defined()) {
      pieces.push_back(torch::zeros({params_[i].numel()}, buffer_.options()));
      continue;
    }
    TORCH_CHECK(g.numel() == params_[i].numel(), "FlatParameters: gradient ", i, " has ", g.numel(),
                " elements, its parameter ", params_[i].numel());
    pieces.push_back(g.reshape(-1).to(torch::kFloat32));
  }
  if (!pieces.empty()) torch::cat_out(out, pieces, 0);
}

}  // namespace viper::models
