// TLS settings of one process (the run config's `tls:` section, or a serve command's flags).
// TLS is on when a CA file is named: servers then present cert_file/key_file, clients verify the
// server against ca_file and present cert_file/key_file when they have them (mutual TLS), and
// with `mutual` servers require and verify client certificates against ca_file. Off, every
// service speaks plaintext gRPC and says so when it starts (for loopback development).
#pragma once

#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace viper {

struct TlsOptions {
  std::string ca_file;    // PEM: the CA that signs servers' (and, under mutual, clients') certificates
  std::string cert_file;  // PEM certificate chain of this process
  std::string key_file;   // PEM private key of cert_file
  bool mutual = false;    // servers: require client certificates signed by ca_file
  // Clients: the name the server's certificate must carry, when it is not the target's host
  // (e.g. connecting through a relay or by IP address). Empty: the target's host.
  std::string server_name;
  // The learner, under mutual TLS: an actor's episodes (and its weight stream, when it names
  // itself) must come with a client certificate that names that actor, "actor-<index>", as its
  // subject CN or a DNS subjectAltName; otherwise any certificate holder may send as any actor.
  bool bind_actor_ids = false;

  bool enabled() const { return !ca_file.empty(); }
  // Consistency only (files are read when credentials are made): a certificate needs its key,
  // mutual needs TLS on, bind_actor_ids needs mutual.
  absl::Status Validate() const;
};

}  // namespace viper

namespace YAML {
class Node;
}

namespace viper {

// The top-level `tls:` section of a YAML config (keys ca_file, cert_file, key_file, mutual,
// server_name, bind_actor_ids); default options when the section is absent. Errors name `source` and the key.
absl::StatusOr<TlsOptions> ParseTlsSection(const YAML::Node& root, absl::string_view source);

}  // namespace viper
