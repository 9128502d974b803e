// Episode <-> proto/learner.proto conversion and the validation every episode passes before the
// learner stores it. Limits are generous for ALFWorld (a few dozen admissible commands, episodes of
// at most 50..100 steps) yet bound what one malformed or hostile actor can make the learner hold.
#pragma once

#include <cstddef>
#include <cstdint>

#include "absl/status/status.h"
#include "protocol/episode.h"
#include "proto/learner.pb.h"

namespace viper::protocol {

namespace v1 = ::viper::learner::v1;

inline constexpr uint32_t kLearnerProtocolVersion = 1;

inline constexpr size_t kMaxActorIdLength = 64;
inline constexpr size_t kMaxSteps = 1000;
inline constexpr size_t kMaxCandidates = 512;
inline constexpr size_t kMaxActionBytes = 512;  // each candidate and past action
inline constexpr size_t kMaxPastActions = 5;
inline constexpr size_t kMaxTextBytes = 16 << 10;  // goal, description
inline constexpr size_t kMaxTaskTypeLength = 64;
inline constexpr size_t kMaxGameLength = 256;
// log_softmax can round a probability-1 choice to a tiny positive value; more is a bug.
inline constexpr float kMaxBehaviourLogp = 1e-5f;

void ToProto(const EpisodeId& id, v1::EpisodeId* out);
void ToProto(const Episode& episode, v1::Episode* out);
v1::Episode ToProto(const Episode& episode);
EpisodeId FromProto(const v1::EpisodeId& id);
// Plain copy, no checks: run ValidateEpisode on the result before trusting it.
Episode FromProto(const v1::Episode& episode);
// Moves the strings out of `episode` (which is left valid but unspecified).
Episode FromProto(v1::Episode&& episode);

// OK, or INVALID_ARGUMENT naming the first offending field with its step index, e.g.
// "steps[3].candidates[2] is 600 bytes (max 512)". Checks: actor_id 1..64 printable ASCII without
// spaces; policy_version >= 0; task_type 1..64 of [a-z0-9_]; game <= 256 bytes; 1..1000 steps; per
// step goal/description <= 16 KiB, <= 5 past actions of <= 512 bytes, 1..512 candidates of 1..512
// bytes, chosen in range, finite behaviour_logp <= 0 (1e-5 rounding slack), finite value and
// reward, done on the last step and on no other.
absl::Status ValidateEpisode(const Episode& episode);

// Checks `actor_id` alone (also used for WatchRequest.actor_id); `field` names it in the message.
absl::Status ValidateActorId(absl::string_view actor_id, absl::string_view field = "id.actor_id");

// "actor/incarnation/seq", for logs and ack reasons.
std::string EpisodeIdString(const EpisodeId& id);

}  // namespace viper::protocol
