// Shared-token authentication for gRPC services: the client sends metadata
// `authorization: Bearer <token>` and the server compares it with its configured token.
#pragma once

#include <cstddef>

#include "absl/status/status.h"
#include "common/validation.h"
#include "absl/strings/string_view.h"
#include "grpcpp/client_context.h"
#include "grpcpp/server_context.h"

namespace viper {

// OK when `expected` is empty (auth disabled) or the call carries exactly one
// `authorization: Bearer <expected>` entry; UNAUTHENTICATED otherwise. The token itself never
// appears in the message.
absl::Status CheckBearerToken(const grpc::ServerContextBase& context, absl::string_view expected);

// Adds the metadata CheckBearerToken looks for; does nothing when `token` is empty.
void AttachBearerToken(grpc::ClientContext* context, absl::string_view token);

// FindNonTokenByte and CheckPrintableToken (the token alphabet) are in common/validation.h.

}  // namespace viper
