#include "common/grpc/tls.h"

#include <openssl/err.h>
#include <openssl/pem.h>
#include <openssl/x509.h>

#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/time/clock.h"
#include "grpc/grpc_security_constants.h"
#include "common/file_io.h"
#include "common/grpc/tls_probe.h"

namespace viper {
namespace {

absl::Status Bad(const std::string& key, const std::string& path, absl::string_view why) {
  return absl::InvalidArgumentError(absl::StrCat("tls.", key, " ", path, ": ", why));
}

struct BioFree { void operator()(BIO* b) const { BIO_free(b); } };
struct X509Free { void operator()(X509* x) const { X509_free(x); } };
struct KeyFree { void operator()(EVP_PKEY* k) const { EVP_PKEY_free(k); } };

std::unique_ptr<BIO, BioFree> MemoryBio(const std::string& pem) {
  return std::unique_ptr<BIO, BioFree>(BIO_new_mem_buf(pem.data(), static_cast<int>(pem.size())));
}

// The file's text when it holds at least one PEM certificate.
absl::StatusOr<std::string> ReadCertificates(const std::string& key, const std::string& path) {
  absl::StatusOr<std::string> pem = ReadTextFile(path);
  if (!pem.ok()) return Bad(key, path, pem.status().message());
  std::unique_ptr<X509, X509Free> first(PEM_read_bio_X509(MemoryBio(*pem).get(), nullptr, nullptr, nullptr));
  if (first == nullptr) return Bad(key, path, "holds no PEM certificate");
  return *pem;
}

// The key's text when it is a PEM private key that belongs to the certificate in `cert_pem`.
absl::StatusOr<std::string> ReadKeyFor(const std::string& cert_pem, const TlsOptions& tls) {
  absl::StatusOr<std::string> pem = ReadTextFile(tls.key_file);
  if (!pem.ok()) return Bad("key_file", tls.key_file, pem.status().message());
  std::unique_ptr<EVP_PKEY, KeyFree> key(PEM_read_bio_PrivateKey(MemoryBio(*pem).get(), nullptr, nullptr, nullptr));
  if (key == nullptr) return Bad("key_file", tls.key_file, "holds no PEM private key (or it is encrypted)");
  std::unique_ptr<X509, X509Free> cert(PEM_read_bio_X509(MemoryBio(cert_pem).get(), nullptr, nullptr, nullptr));
  if (X509_check_private_key(cert.get(), key.get()) != 1) {
    ERR_clear_error();
    return Bad("key_file", tls.key_file, absl::StrCat("is not the key of tls.cert_file ", tls.cert_file));
  }
  return *pem;
}

}  // namespace

absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> MakeServerCredentials(const TlsOptions& tls) {
  if (absl::Status s = tls.Validate(); !s.ok()) return s;
  if (!tls.enabled()) return grpc::InsecureServerCredentials();
  if (tls.cert_file.empty()) {
    return absl::InvalidArgumentError(
        "TLS is on (tls.ca_file) and this process serves gRPC: it needs tls.cert_file and tls.key_file");
  }
  absl::StatusOr<std::string> ca = ReadCertificates("ca_file", tls.ca_file);
  if (!ca.ok()) return ca.status();
  absl::StatusOr<std::string> cert = ReadCertificates("cert_file", tls.cert_file);
  if (!cert.ok()) return cert.status();
  absl::StatusOr<std::string> key = ReadKeyFor(*cert, tls);
  if (!key.ok()) return key.status();
  grpc::SslServerCredentialsOptions options(
      tls.mutual ? GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY
                 : GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE);
  options.pem_root_certs = *ca;
  options.pem_key_cert_pairs.push_back({*key, *cert});
  return grpc::SslServerCredentials(options);
}

std::string DescribeServerTransport(const TlsOptions& tls, const std::string& address) {
  if (!tls.enabled()) {
    return absl::StrCat("plaintext gRPC on ", address,
                        " (no tls.ca_file): for loopback development; anyone who reaches this port "
                        "can read the traffic");
  }
  return absl::StrCat("TLS on ", address, " with certificate ", tls.cert_file,
                      tls.mutual ? absl::StrCat("; mutual: clients need a certificate signed by ", tls.ca_file)
                                 : std::string("; clients are not asked for certificates"));
}

namespace {

// A verdict only when two probes a second apart agree: a server killed or restarting while one
// probe runs (it accepts, then closes) must not read as a TLS problem, which ends the client.
TlsProbeResult ConfirmedProbe(const std::string& target, const TlsOptions& tls) {
  const TlsProbeResult first = ProbeTls(target, tls, absl::Seconds(3));
  if (first.detail.empty()) return first;
  absl::SleepFor(absl::Seconds(1));
  TlsProbeResult second = ProbeTls(target, tls, absl::Seconds(3));
  if (second.verdict != first.verdict) return TlsProbeResult{TlsProbeVerdict::kClosed, ""};
  return second;
}

}  // namespace

TlsDiagnoser::TlsDiagnoser(std::string target, TlsOptions tls, absl::Duration min_interval)
    : target_(std::move(target)), tls_(std::move(tls)), min_interval_(min_interval) {}

std::string TlsDiagnoser::Explain() {
  absl::MutexLock lock(&mu_);
  if (absl::Now() - last_probe_ < min_interval_) return last_reason_;
  const TlsProbeResult probe = ConfirmedProbe(target_, tls_);
  last_probe_ = absl::Now();
  last_reason_ = probe.detail.empty() ? "" : absl::StrCat("TLS to ", target_, ": ", probe.detail);
  return last_reason_;
}

absl::Status TlsDiagnoser::Refine(const absl::Status& failure) {
  if (failure.code() != absl::StatusCode::kUnavailable) return failure;
  const std::string reason = Explain();
  if (reason.empty()) return failure;
  return absl::FailedPreconditionError(absl::StrCat(reason, " [gRPC: ", failure.message(), "]"));
}

absl::Status PreflightTls(const std::string& target, const TlsOptions& tls) {
  const TlsProbeResult probe = ConfirmedProbe(target, tls);
  if (probe.detail.empty()) return absl::OkStatus();
  return absl::FailedPreconditionError(absl::StrCat("TLS to ", target, ": ", probe.detail));
}

ChannelSecurity ChannelSecurity::Plaintext() {
  return ChannelSecurity(TlsOptions{}, grpc::InsecureChannelCredentials());
}

absl::StatusOr<ChannelSecurity> ChannelSecurity::Load(const TlsOptions& tls) {
  if (absl::Status s = tls.Validate(); !s.ok()) return s;
  if (!tls.enabled()) return Plaintext();
  grpc::SslCredentialsOptions options;
  absl::StatusOr<std::string> ca = ReadCertificates("ca_file", tls.ca_file);
  if (!ca.ok()) return ca.status();
  options.pem_root_certs = *ca;
  if (!tls.cert_file.empty()) {
    absl::StatusOr<std::string> cert = ReadCertificates("cert_file", tls.cert_file);
    if (!cert.ok()) return cert.status();
    absl::StatusOr<std::string> key = ReadKeyFor(*cert, tls);
    if (!key.ok()) return key.status();
    options.pem_cert_chain = *cert;
    options.pem_private_key = *key;
  }
  return ChannelSecurity(tls, grpc::SslCredentials(options));
}

void ChannelSecurity::ApplyTo(grpc::ChannelArguments* args) const {
  if (!tls_.server_name.empty()) args->SetSslTargetNameOverride(tls_.server_name);
}

std::shared_ptr<TlsDiagnoser> ChannelSecurity::DiagnoserFor(const std::string& target) const {
  return std::make_shared<TlsDiagnoser>(target, tls_);
}

absl::Status CheckPeerIsActor(const grpc::ServerContextBase& context, const TlsOptions& tls,
                              const std::string& actor_id) {
  if (!tls.bind_actor_ids) return absl::OkStatus();
  std::shared_ptr<const grpc::AuthContext> auth = context.auth_context();
  std::vector<std::string> names;
  if (auth != nullptr) {
    for (const char* property : {GRPC_X509_CN_PROPERTY_NAME, GRPC_X509_SAN_PROPERTY_NAME}) {
      for (const grpc::string_ref& name : auth->FindPropertyValues(property)) {
        if (absl::string_view(name.data(), name.size()) == actor_id) return absl::OkStatus();
        names.emplace_back(name.data(), name.size());
      }
    }
  }
  return absl::PermissionDeniedError(absl::StrCat(
      "the client certificate does not name ", actor_id, " (it names ",
      names.empty() ? std::string("nothing") : absl::StrJoin(names, ", "),
      "); with tls.bind_actor_ids each actor presents a certificate whose subject CN or a DNS "
      "subjectAltName is its id"));
}

}  // namespace viper
