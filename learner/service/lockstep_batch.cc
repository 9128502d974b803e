#include "learner/service/lockstep_batch.h"

#include <algorithm>
#include <cassert>
#include <tuple>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"

namespace viper::learner {

int ActorIndex(const std::string& actor_id) {
  constexpr absl::string_view kPrefix = "actor-";
  if (!absl::StartsWith(actor_id, kPrefix)) return -1;
  const absl::string_view digits = absl::string_view(actor_id).substr(kPrefix.size());
  if (digits.empty() || (digits.size() > 1 && digits[0] == '0'))
    return -1;  // one spelling per index
  int index = 0;
  if (!absl::SimpleAtoi(digits, &index) || index < 0) return -1;
  return index;
}

LockstepBatch::LockstepBatch(int actors, int share) : actors_(actors), share_(share) {
  assert(actors > 0 && share > 0 && "RunConfig::Validate refuses lockstep without both");
}

LockstepBatch::Verdict LockstepBatch::Offer(const protocol::EpisodeId& id) {
  const int index = ActorIndex(id.actor_id);
  if (index < 0 || index >= actors_) return Verdict::kNotRunActor;
  int& taken = taken_[index];
  if (taken >= share_) return Verdict::kSurplus;
  if (++taken == share_) ++complete_actors_;
  return Verdict::kUse;
}

std::string LockstepBatch::Missing() const {
  std::vector<std::string> parts;
  for (int i = 0; i < actors_; ++i) {
    auto it = taken_.find(i);
    const int taken = it == taken_.end() ? 0 : it->second;
    if (taken < share_) parts.push_back(absl::StrFormat("actor-%d (%d of %d)", i, taken, share_));
  }
  return absl::StrJoin(parts, ", ");
}

void LockstepBatch::Order(std::vector<protocol::Episode>* episodes) {
  std::sort(episodes->begin(), episodes->end(),
            [](const protocol::Episode& a, const protocol::Episode& b) {
              return std::make_tuple(ActorIndex(a.id.actor_id), a.id.incarnation, a.id.seq) <
                     std::make_tuple(ActorIndex(b.id.actor_id), b.id.incarnation, b.id.seq);
            });
}

}  // namespace viper::learner
