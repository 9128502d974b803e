#include "captioner_service/caption_client.h"

#include <algorithm>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "common/grpc/client_channel.h"
#include "common/grpc/grpc_auth.h"
#include "grpcpp/create_channel.h"
#include "grpcpp/security/credentials.h"
#include "grpcpp/support/channel_arguments.h"

namespace viper::captioner_service {

absl::Status CaptionClientOptions::Validate() const {
  if (deadline <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError("CaptionClientOptions.deadline must be positive");
  }
  if (attempt_timeout <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError("CaptionClientOptions.attempt_timeout must be positive");
  }
  if (max_retries < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("CaptionClientOptions.max_retries must be >= 0, got ", max_retries));
  }
  if (initial_backoff <= absl::ZeroDuration() || max_backoff < initial_backoff) {
    return absl::InvalidArgumentError(
        "CaptionClientOptions needs 0 < initial_backoff <= max_backoff");
  }
  if (!(backoff_multiplier >= 1.0)) {
    return absl::InvalidArgumentError("CaptionClientOptions.backoff_multiplier must be >= 1");
  }
  return absl::OkStatus();
}

absl::Status FromGrpcStatus(const grpc::Status& status) {
  if (status.ok()) return absl::OkStatus();
  // absl and gRPC share the canonical code numbering.
  return absl::Status(static_cast<absl::StatusCode>(status.error_code()), status.error_message());
}

v1::CaptionRequest MakeCaptionRequest(const std::vector<Image>& images,
                                      const CaptionSettings& settings) {
  v1::CaptionRequest request;
  request.set_protocol_version(1);
  request.set_task(settings.task);
  v1::GenerationOptions* g = request.mutable_generation();
  g->set_max_new_tokens(settings.max_new_tokens);
  g->set_num_beams(settings.num_beams);
  g->set_repetition_penalty(settings.repetition_penalty);
  g->set_no_repeat_ngram_size(settings.no_repeat_ngram_size);
  request.mutable_images()->Reserve(static_cast<int>(images.size()));
  for (const Image& image : images) {
    v1::RawImage* raw = request.add_images()->mutable_raw();
    raw->set_width(image.width);
    raw->set_height(image.height);
    raw->set_rgb(image.rgb);
  }
  return request;
}

std::shared_ptr<grpc::Channel> CreateCaptionChannel(const std::string& target,
                                                    const ChannelSecurity& security,
                                                    int max_send_message_bytes) {
  grpc::ChannelArguments args;
  security.ApplyTo(&args);
  args.SetMaxSendMessageSize(max_send_message_bytes);
  // Every address the name resolves to takes requests in turn: replicas behind one DNS name (a
  // Kubernetes headless Service) share the load, and one that dies is dropped from the rotation.
  args.SetServiceConfigJSON(R"({"loadBalancingConfig": [{"round_robin": {}}]})");
  // Reconnect within 2 s of a captioner coming back; a connection a partition left dead (packets
  // dropped, no reset) is noticed within 15 s, also while the actor waits for weights.
  ClientChannelPolicy policy;
  policy.keepalive_time = absl::Seconds(10);
  policy.keepalive_timeout = absl::Seconds(5);
  policy.ping_without_calls = true;
  ApplyClientChannelPolicy(policy, &args);
  return grpc::CreateCustomChannel(target, security.credentials(), args);
}

CaptionClient::CaptionClient(std::shared_ptr<grpc::ChannelInterface> channel,
                             CaptionClientOptions options)
    : CaptionClient(v1::CaptionerService::NewStub(channel), std::move(options)) {
  channel_ = std::move(channel);
}

CaptionClient::CaptionClient(std::unique_ptr<v1::CaptionerService::StubInterface> stub,
                             CaptionClientOptions options)
    : stub_(std::move(stub)), options_(std::move(options)) {
  std::random_device device;
  rng_.seed(options_.jitter_seed != 0 ? options_.jitter_seed
                                      : (uint64_t{device()} << 32) ^ device());
}

std::string CaptionClient::model_id() const {
  absl::MutexLock lock(&mu_);
  return model_id_;
}

absl::Duration CaptionClient::Jitter(absl::Duration backoff) {
  absl::MutexLock lock(&mu_);
  std::uniform_real_distribution<double> fraction(0.5, 1.0);
  return backoff * fraction(rng_);
}

grpc::Status CaptionClient::CallWithRetries(
    absl::Time deadline, const std::function<grpc::Status(grpc::ClientContext*)>& attempt) {
  absl::Duration backoff = options_.initial_backoff;
  for (int tries = 0;; ++tries) {
    grpc::ClientContext context;
    const absl::Time attempt_deadline = std::min(deadline, absl::Now() + options_.attempt_timeout);
    context.set_deadline(absl::ToChronoTime(attempt_deadline));
    AttachBearerToken(&context, options_.auth_token);
    grpc::Status status = attempt(&context);
    // Anything but UNAVAILABLE, or an attempt that ran out of its own time while the call's
    // remains, is an answer: retrying INVALID_ARGUMENT cannot help, and RESOURCE_EXHAUSTED /
    // the call's DEADLINE_EXCEEDED are the caller's to pace.
    const bool attempt_timed_out =
        status.error_code() == grpc::StatusCode::DEADLINE_EXCEEDED && attempt_deadline < deadline;
    if ((status.error_code() != grpc::StatusCode::UNAVAILABLE && !attempt_timed_out) ||
        tries >= options_.max_retries) {
      return status;
    }
    if (status.error_code() == grpc::StatusCode::UNAVAILABLE && options_.tls_diagnoser != nullptr) {
      const std::string reason = options_.tls_diagnoser->Explain();
      if (!reason.empty()) {
        return grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                            absl::StrCat(reason, " [gRPC: ", status.error_message(), "]"));
      }
    }
    const absl::Duration wait = Jitter(backoff);
    if (absl::Now() + wait >= deadline) return status;
    if (options_.sleep) {
      options_.sleep(wait);
    } else if (channel_ != nullptr) {
      WaitPollingChannel(channel_.get(), absl::Now() + wait, {});  // a reconnect needs polling
    } else {
      absl::SleepFor(wait);
    }
    backoff = std::min(backoff * options_.backoff_multiplier, options_.max_backoff);
  }
}

absl::StatusOr<std::vector<CaptionResult>> CaptionClient::Caption(const std::vector<Image>& images,
                                                                  const CaptionSettings& settings) {
  if (absl::Status s = options_.Validate(); !s.ok()) return s;
  if (images.empty()) return std::vector<CaptionResult>{};
  const v1::CaptionRequest request = MakeCaptionRequest(images, settings);
  v1::CaptionResponse response;
  const grpc::Status status =
      CallWithRetries(absl::Now() + options_.deadline, [&](grpc::ClientContext* context) {
        response.Clear();
        return stub_->Caption(context, request, &response);
      });
  if (!status.ok()) return FromGrpcStatus(status);
  if (response.captions_size() != static_cast<int>(images.size())) {
    return absl::InternalError(absl::StrCat("server answered ", response.captions_size(),
                                            " captions for ", images.size(), " images"));
  }
  std::vector<CaptionResult> out;
  out.reserve(images.size());
  for (v1::Caption& c : *response.mutable_captions()) {
    out.push_back(CaptionResult{std::move(*c.mutable_text()), c.cached()});
  }
  absl::MutexLock lock(&mu_);
  model_id_ = response.model_id();
  return out;
}

absl::StatusOr<v1::HealthResponse> CaptionClient::Health() {
  if (absl::Status s = options_.Validate(); !s.ok()) return s;
  v1::HealthResponse response;
  const grpc::Status status =
      CallWithRetries(absl::Now() + options_.deadline, [&](grpc::ClientContext* context) {
        return stub_->Health(context, v1::HealthRequest(), &response);
      });
  if (!status.ok()) return FromGrpcStatus(status);
  return response;
}

}  // namespace viper::captioner_service
