#include "common/grpc/tls_probe.h"

#include <fcntl.h>
#include <netdb.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <arpa/inet.h>
#include <openssl/err.h>
#include <openssl/ssl.h>
#include <openssl/x509v3.h>

#include <memory>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/strip.h"

namespace viper {
namespace {

struct SplitTarget {
  std::string host;
  std::string port;
};

// host:port, [v6]:port, and gRPC's dns:/// prefix.
bool Split(std::string target, SplitTarget* out) {
  absl::string_view t = target;
  absl::ConsumePrefix(&t, "dns:///");
  absl::ConsumePrefix(&t, "ipv4:");
  const size_t colon = t.rfind(':');
  if (colon == absl::string_view::npos || colon == 0) return false;
  absl::string_view host = t.substr(0, colon);
  if (absl::ConsumePrefix(&host, "[")) absl::ConsumeSuffix(&host, "]");
  out->host = std::string(host);
  out->port = std::string(t.substr(colon + 1));
  return !out->port.empty();
}

bool IsIpAddress(const std::string& host) {
  unsigned char buffer[16];
  return inet_pton(AF_INET, host.c_str(), buffer) == 1 || inet_pton(AF_INET6, host.c_str(), buffer) == 1;
}

struct FdCloser {
  void operator()(int* fd) const {
    if (*fd >= 0) close(*fd);
    delete fd;
  }
};
using UniqueFd = std::unique_ptr<int, FdCloser>;

// A connected blocking socket whose reads and writes time out at `deadline`, or -1.
UniqueFd Connect(const SplitTarget& target, absl::Time deadline) {
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  addrinfo* found = nullptr;
  if (getaddrinfo(target.host.c_str(), target.port.c_str(), &hints, &found) != 0) {
    return UniqueFd(new int(-1));
  }
  std::unique_ptr<addrinfo, decltype(&freeaddrinfo)> addresses(found, &freeaddrinfo);
  for (addrinfo* a = found; a != nullptr; a = a->ai_next) {
    UniqueFd fd(new int(socket(a->ai_family, a->ai_socktype | SOCK_NONBLOCK, a->ai_protocol)));
    if (*fd < 0) continue;
    if (connect(*fd, a->ai_addr, a->ai_addrlen) != 0) {
      if (errno != EINPROGRESS) continue;
      pollfd p{*fd, POLLOUT, 0};
      const int wait_ms = static_cast<int>(absl::ToInt64Milliseconds(deadline - absl::Now()));
      if (wait_ms <= 0 || poll(&p, 1, wait_ms) != 1) continue;
      int error = 0;
      socklen_t length = sizeof(error);
      if (getsockopt(*fd, SOL_SOCKET, SO_ERROR, &error, &length) != 0 || error != 0) continue;
    }
    fcntl(*fd, F_SETFL, fcntl(*fd, F_GETFL) & ~O_NONBLOCK);
    const absl::Duration left = std::max(deadline - absl::Now(), absl::Milliseconds(100));
    timeval tv = absl::ToTimeval(left);
    setsockopt(*fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
    setsockopt(*fd, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof(tv));
    return fd;
  }
  return UniqueFd(new int(-1));
}

// What the handshake callbacks saw.
struct Observed {
  bool client_cert_requested = false;
  std::string leaf_names;   // the server certificate's subject alternative names (or CN)
  std::string leaf_issuer;  // its issuer
};

int ObservedIndex() {
  static const int index = SSL_get_ex_new_index(0, nullptr, nullptr, nullptr, nullptr);
  return index;
}

Observed* ObservedOf(SSL* ssl) { return static_cast<Observed*>(SSL_get_ex_data(ssl, ObservedIndex())); }

std::string NameOf(const X509_NAME* name) {
  char buffer[512];
  X509_NAME_oneline(name, buffer, sizeof(buffer));
  return buffer;
}

std::string SubjectNames(X509* cert) {
  std::vector<std::string> names;
  GENERAL_NAMES* sans =
      static_cast<GENERAL_NAMES*>(X509_get_ext_d2i(cert, NID_subject_alt_name, nullptr, nullptr));
  for (int i = 0; sans != nullptr && i < sk_GENERAL_NAME_num(sans); ++i) {
    const GENERAL_NAME* n = sk_GENERAL_NAME_value(sans, i);
    if (n->type == GEN_DNS) {
      names.push_back(absl::StrCat("DNS:", reinterpret_cast<const char*>(ASN1_STRING_get0_data(n->d.dNSName))));
    } else if (n->type == GEN_IPADD) {
      const int length = ASN1_STRING_length(n->d.iPAddress);
      char text[INET6_ADDRSTRLEN] = "?";
      inet_ntop(length == 4 ? AF_INET : AF_INET6, ASN1_STRING_get0_data(n->d.iPAddress), text, sizeof(text));
      names.push_back(absl::StrCat("IP:", text));
    }
  }
  GENERAL_NAMES_free(sans);
  if (names.empty()) names.push_back(absl::StrCat("subject ", NameOf(X509_get_subject_name(cert))));
  return absl::StrJoin(names, ", ");
}

int RememberLeaf(int preverify_ok, X509_STORE_CTX* store) {
  SSL* ssl = static_cast<SSL*>(X509_STORE_CTX_get_ex_data(store, SSL_get_ex_data_X509_STORE_CTX_idx()));
  X509* cert = X509_STORE_CTX_get_current_cert(store);
  if (Observed* seen = ObservedOf(ssl); seen != nullptr && cert != nullptr &&
                                        X509_STORE_CTX_get_error_depth(store) == 0) {
    seen->leaf_names = SubjectNames(cert);
    seen->leaf_issuer = NameOf(X509_get_issuer_name(cert));
  }
  return preverify_ok;
}

int NoteCertificateRequest(SSL* ssl, X509** /*cert*/, EVP_PKEY** /*key*/) {
  if (Observed* seen = ObservedOf(ssl); seen != nullptr) seen->client_cert_requested = true;
  return 0;  // send none
}

std::string LastOpenSslReason() {
  unsigned long code = 0, last = 0;
  while ((code = ERR_get_error()) != 0) last = code;
  if (last == 0) return "connection closed during the handshake";
  const char* reason = ERR_reason_error_string(last);
  return reason != nullptr ? reason : absl::StrCat("OpenSSL error ", last);
}

struct SslCtxFree { void operator()(SSL_CTX* c) const { SSL_CTX_free(c); } };
struct SslFree { void operator()(SSL* s) const { SSL_free(s); } };

TlsProbeResult Result(TlsProbeVerdict verdict, std::string detail) { return {verdict, std::move(detail)}; }

TlsProbeResult FromVerifyError(long error, const std::string& name, const TlsOptions& tls,
                               const Observed& seen) {
  switch (error) {
    case X509_V_ERR_HOSTNAME_MISMATCH:
    case X509_V_ERR_IP_ADDRESS_MISMATCH:
      return Result(TlsProbeVerdict::kWrongName,
                    absl::StrCat("the server's certificate is for ", seen.leaf_names, ", not '", name,
                                 "' (set tls.server_name if the name differs on purpose)"));
    case X509_V_ERR_UNABLE_TO_GET_ISSUER_CERT_LOCALLY:
    case X509_V_ERR_UNABLE_TO_GET_ISSUER_CERT:
    case X509_V_ERR_UNABLE_TO_VERIFY_LEAF_SIGNATURE:
    case X509_V_ERR_SELF_SIGNED_CERT_IN_CHAIN:
    case X509_V_ERR_DEPTH_ZERO_SELF_SIGNED_CERT:
    case X509_V_ERR_CERT_SIGNATURE_FAILURE:
      return Result(TlsProbeVerdict::kUnknownCa,
                    absl::StrCat("the server's certificate (issuer ", seen.leaf_issuer,
                                 ") is not signed by the CA in tls.ca_file ", tls.ca_file));
    default:
      return Result(TlsProbeVerdict::kOther, absl::StrCat("the server's certificate fails verification: ",
                                                          X509_verify_cert_error_string(error)));
  }
}

// A failure after the client finished its side of the handshake: under TLS 1.3 a server that
// refuses the client's certificate says so with an alert on the first read.
TlsProbeResult FromServerAlert(const std::string& reason, const TlsOptions& tls, const Observed& seen) {
  const bool has_cert = !tls.cert_file.empty();
  if (absl::StrContains(reason, "certificate required") || (seen.client_cert_requested && !has_cert)) {
    return Result(TlsProbeVerdict::kClientCertRequired,
                  absl::StrCat("the server requires a client certificate (mutual TLS) and this client "
                               "has none: set tls.cert_file and tls.key_file (server said: ", reason, ")"));
  }
  if (has_cert && (absl::StrContains(reason, "alert") || absl::StrContains(reason, "eof"))) {
    return Result(TlsProbeVerdict::kClientCertRejected,
                  absl::StrCat("the server refused this client's certificate ", tls.cert_file, " (server said: ",
                               reason, "): is it signed by the CA the server trusts, and does it allow "
                               "client authentication (extendedKeyUsage clientAuth)?"));
  }
  return Result(TlsProbeVerdict::kOther, absl::StrCat("TLS handshake failed: ", reason));
}

}  // namespace

// A write to a connection the server already closed raises SIGPIPE, which would end the process:
// this thread blocks it while probing and takes any that came before unblocking.
class SigpipeBlocked {
 public:
  SigpipeBlocked() {
    sigemptyset(&pipe_);
    sigaddset(&pipe_, SIGPIPE);
    pthread_sigmask(SIG_BLOCK, &pipe_, &previous_);
  }
  ~SigpipeBlocked() {
    const timespec now{0, 0};
    while (sigtimedwait(&pipe_, nullptr, &now) == SIGPIPE) {
    }
    pthread_sigmask(SIG_SETMASK, &previous_, nullptr);
  }

 private:
  sigset_t pipe_;
  sigset_t previous_;
};

TlsProbeResult ProbeTls(const std::string& target, const TlsOptions& tls, absl::Duration timeout) {
  const SigpipeBlocked no_sigpipe;
  const absl::Time deadline = absl::Now() + timeout;
  SplitTarget split;
  if (!Split(target, &split)) return Result(TlsProbeVerdict::kOther, absl::StrCat("target '", target, "' is not host:port"));
  UniqueFd fd = Connect(split, deadline);
  if (*fd < 0) return Result(TlsProbeVerdict::kUnreachable, "");

  std::unique_ptr<SSL_CTX, SslCtxFree> ctx(SSL_CTX_new(TLS_client_method()));
  if (ctx == nullptr) return Result(TlsProbeVerdict::kOther, "cannot create an OpenSSL context");
  SSL_CTX_set_min_proto_version(ctx.get(), TLS1_2_VERSION);
  static const unsigned char kAlpnH2[] = {2, 'h', '2'};
  SSL_CTX_set_alpn_protos(ctx.get(), kAlpnH2, sizeof(kAlpnH2));
  const std::string name = tls.server_name.empty() ? split.host : tls.server_name;
  if (tls.enabled()) {
    if (SSL_CTX_load_verify_locations(ctx.get(), tls.ca_file.c_str(), nullptr) != 1) {
      return Result(TlsProbeVerdict::kOther, absl::StrCat("cannot read tls.ca_file ", tls.ca_file, ": ", LastOpenSslReason()));
    }
    SSL_CTX_set_verify(ctx.get(), SSL_VERIFY_PEER, RememberLeaf);
    if (!tls.cert_file.empty() &&
        (SSL_CTX_use_certificate_chain_file(ctx.get(), tls.cert_file.c_str()) != 1 ||
         SSL_CTX_use_PrivateKey_file(ctx.get(), tls.key_file.c_str(), SSL_FILETYPE_PEM) != 1)) {
      return Result(TlsProbeVerdict::kOther, absl::StrCat("cannot load tls.cert_file/key_file: ", LastOpenSslReason()));
    }
  } else {
    SSL_CTX_set_verify(ctx.get(), SSL_VERIFY_NONE, nullptr);
  }
  SSL_CTX_set_client_cert_cb(ctx.get(), NoteCertificateRequest);

  std::unique_ptr<SSL, SslFree> ssl(SSL_new(ctx.get()));
  Observed seen;
  SSL_set_ex_data(ssl.get(), ObservedIndex(), &seen);
  SSL_set_fd(ssl.get(), *fd);
  if (IsIpAddress(name)) {
    X509_VERIFY_PARAM_set1_ip_asc(SSL_get0_param(ssl.get()), name.c_str());
  } else {
    SSL_set_tlsext_host_name(ssl.get(), name.c_str());
    SSL_set1_host(ssl.get(), name.c_str());
  }
  ERR_clear_error();
  if (SSL_connect(ssl.get()) != 1) {
    if (!tls.enabled()) return Result(TlsProbeVerdict::kAccepted, "");  // plaintext both ends
    if (const long v = SSL_get_verify_result(ssl.get()); v != X509_V_OK) {
      if (seen.leaf_issuer.empty()) {
        // The verify callback may not have seen the leaf (OpenSSL reports some chain errors
        // without it); the certificate the server sent is still on the connection.
        STACK_OF(X509)* chain = SSL_get_peer_cert_chain(ssl.get());
        X509* leaf = SSL_get0_peer_certificate(ssl.get());
        if (leaf == nullptr && chain != nullptr && sk_X509_num(chain) > 0) leaf = sk_X509_value(chain, 0);
        if (leaf != nullptr) {
          seen.leaf_names = SubjectNames(leaf);
          seen.leaf_issuer = NameOf(X509_get_issuer_name(leaf));
        } else {
          seen.leaf_issuer = "unknown";
        }
      }
      return FromVerifyError(v, name, tls, seen);
    }
    const std::string reason = LastOpenSslReason();
    if (absl::StrContains(reason, "alert")) return FromServerAlert(reason, tls, seen);
    // An end of stream without a byte of TLS from the server is no verdict: a plaintext server
    // answers a ClientHello with its HTTP/2 preface ("wrong version number"), while a server
    // being killed, or a relay whose upstream is down, just closes. Calling that "no TLS" made a
    // captioner restart fatal to its clients.
    const bool closed = reason == "connection closed during the handshake" || absl::StrContains(reason, "unexpected eof");
    if (closed && seen.leaf_issuer.empty() && !seen.client_cert_requested) {
      return Result(TlsProbeVerdict::kClosed, "");
    }
    if (closed) return FromServerAlert(reason, tls, seen);
    return Result(TlsProbeVerdict::kNoTls,
                  absl::StrCat("the server does not speak TLS (", reason,
                               "); this client has tls.ca_file set: is the server started without TLS?"));
  }
  if (!tls.enabled()) {
    return Result(TlsProbeVerdict::kServerIsTls,
                  "the server speaks TLS and this client is plaintext: set tls.ca_file (and the "
                  "client certificate under mutual TLS)");
  }
  // The HTTP/2 preface and an empty SETTINGS frame: a server that accepted us answers with its
  // own SETTINGS; one that refused our certificate answers with an alert.
  static const char kPreface[] = "PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n\0\0\0\4\0\0\0\0\0";
  SSL_write(ssl.get(), kPreface, sizeof(kPreface) - 1);
  char reply[64];
  ERR_clear_error();
  const int read = SSL_read(ssl.get(), reply, sizeof(reply));
  if (read > 0) return Result(TlsProbeVerdict::kAccepted, "");
  const int error = SSL_get_error(ssl.get(), read);
  if (error == SSL_ERROR_SYSCALL && (errno == EAGAIN || errno == EWOULDBLOCK)) {
    return Result(TlsProbeVerdict::kAccepted, "");  // no answer in time: nothing to blame on TLS
  }
  return FromServerAlert(LastOpenSslReason(), tls, seen);
}

}  // namespace viper
