// The batch of one lockstep update (learner.lockstep): exactly `share` episodes from each of the
// run's actors (actor-0 .. actor-{count-1}), all acted by the learner's current version, learned
// from in (actor, incarnation, seq) order. What arrives first no longer decides what is learned
// from, so the same seeds give the same updates however fast each process runs.
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "protocol/episode.h"

namespace viper::learner {

class LockstepBatch {
 public:
  enum class Verdict {
    kUse,          // one of the actor's `share` episodes of this version
    kSurplus,      // the actor's share is already full (a restarted actor played it again)
    kNotRunActor,  // an actor id outside actor-0 .. actor-{count-1}
  };

  LockstepBatch(int actors, int share);

  // Counts an episode of the current version towards its actor's share.
  Verdict Offer(const protocol::EpisodeId& id);
  bool complete() const { return complete_actors_ == actors_; }
  // "actor-1 (3 of 10), actor-4 (0 of 10)": the actors the batch still waits for.
  std::string Missing() const;

  // The order the update learns in: by actor index, then incarnation, then seq.
  static void Order(std::vector<protocol::Episode>* episodes);

 private:
  const int actors_;
  const int share_;
  std::map<int, int> taken_;  // actor index -> episodes used
  int complete_actors_ = 0;
};

// actor-N -> N; -1 for any other id.
int ActorIndex(const std::string& actor_id);

}  // namespace viper::learner
