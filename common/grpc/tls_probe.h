// Why a TLS connection to a gRPC server fails, in words. gRPC reports a failed handshake as
// UNAVAILABLE "failed to connect to all addresses" whatever the cause; this probe makes the same
// handshake itself with OpenSSL (same CA, same client certificate, same expected name) and reads
// OpenSSL's verdict, so a client can say which of its settings is wrong.
#pragma once

#include <string>

#include "absl/time/time.h"
#include "common/tls_options.h"

namespace viper {

enum class TlsProbeVerdict {
  kAccepted,       // the handshake (and the server's first HTTP/2 frame) went through
  kUnreachable,    // no TCP connection within the timeout: nothing to say about TLS
  kClosed,         // connected, then closed before any TLS answer: a server going down or a relay
                   // without its upstream; nothing to blame on TLS either
  kNoTls,          // the server does not speak TLS but this client is configured for it
  kServerIsTls,    // this client is plaintext and the server speaks TLS
  kUnknownCa,      // the server's certificate does not chain to this client's CA file
  kWrongName,      // the server's certificate is for other names
  kClientCertRequired,  // mutual TLS: the server asked for a client certificate, none configured
  kClientCertRejected,  // mutual TLS: the server refused this client's certificate
  kOther,          // another TLS failure (expired certificate, protocol error, ...)
};

struct TlsProbeResult {
  TlsProbeVerdict verdict = TlsProbeVerdict::kAccepted;
  std::string detail;  // a sentence naming the problem; empty for kAccepted, kUnreachable, kClosed
};

// `target` is host:port (as the channel was given it). `tls.enabled()` false probes as a
// plaintext client would and only finds kServerIsTls.
TlsProbeResult ProbeTls(const std::string& target, const TlsOptions& tls, absl::Duration timeout);

}  // namespace viper
