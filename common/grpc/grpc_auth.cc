#include "common/grpc/grpc_auth.h"

#include <iterator>
#include <string>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace viper {
namespace {

constexpr absl::string_view kAuthKey = "authorization";
constexpr absl::string_view kBearerPrefix = "Bearer ";

// Compares without an early exit so the time taken does not reveal how much of a guess matched.
bool ConstantTimeEquals(absl::string_view a, absl::string_view b) {
  unsigned char diff = a.size() == b.size() ? 0 : 1;
  const size_t n = a.size() < b.size() ? a.size() : b.size();
  for (size_t i = 0; i < n; ++i) {
    diff |= static_cast<unsigned char>(a[i] ^ b[i]);
  }
  return diff == 0;
}

}  // namespace

absl::Status CheckBearerToken(const grpc::ServerContextBase& context, absl::string_view expected) {
  if (expected.empty()) return absl::OkStatus();
  const auto& metadata = context.client_metadata();
  const auto range = metadata.equal_range(grpc::string_ref(kAuthKey.data(), kAuthKey.size()));
  if (range.first == range.second) {
    return absl::UnauthenticatedError("missing 'authorization: Bearer <token>' metadata");
  }
  // Several entries would make it ambiguous which one a proxy or log looked at.
  if (std::next(range.first) != range.second) {
    return absl::UnauthenticatedError("more than one 'authorization' metadata entry");
  }
  const absl::string_view value(range.first->second.data(), range.first->second.size());
  if (value.size() < kBearerPrefix.size() ||
      value.substr(0, kBearerPrefix.size()) != kBearerPrefix) {
    return absl::UnauthenticatedError("'authorization' metadata must be 'Bearer <token>'");
  }
  if (!ConstantTimeEquals(value.substr(kBearerPrefix.size()), expected)) {
    return absl::UnauthenticatedError("invalid bearer token");
  }
  return absl::OkStatus();
}

void AttachBearerToken(grpc::ClientContext* context, absl::string_view token) {
  if (token.empty()) return;
  context->AddMetadata(std::string(kAuthKey), absl::StrCat(kBearerPrefix, token));
}


}  // namespace viper
