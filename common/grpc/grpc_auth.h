// Shared-token authentication for gRPC services: the client sends metadata
// `authorization: Bearer <token>` and the server compares it with its configured token.
#pragma once

#include <cstddef>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"
#include "grpcpp/client_context.h"
#include "grpcpp/server_context.h"

namespace viper {

// OK when `expected` is empty (auth disabled) or the call carries exactly one
// `authorization: Bearer <expected>` entry; UNAUTHENTICATED otherwise. The token itself never
// appears in the message.
absl::Status CheckBearerToken(const grpc::ServerContext& context, absl::string_view expected);

// Adds the metadata CheckBearerToken looks for; does nothing when `token` is empty.
void AttachBearerToken(grpc::ClientContext* context, absl::string_view token);

// The position of the first byte of `value` outside printable ASCII without space (0x21..0x7e),
// or absl::string_view::npos when there is none. Tokens and ids travel in gRPC metadata, where
// spaces and control characters do not survive.
size_t FindNonTokenByte(absl::string_view value);

// OK when FindNonTokenByte finds nothing; otherwise INVALID_ARGUMENT "<field> has character 0x..
// at position <k> (allowed: printable ASCII without spaces)".
absl::Status CheckPrintableToken(absl::string_view value, absl::string_view field);

}  // namespace viper
