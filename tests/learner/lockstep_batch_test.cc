#include "learner/service/lockstep_batch.h"

#include <string>
#include <vector>

#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace viper::learner {
namespace {

using Verdict = LockstepBatch::Verdict;

protocol::EpisodeId Id(const std::string& actor, uint64_t incarnation, uint64_t seq) {
  return {actor, incarnation, seq};
}

TEST(ActorIndexTest, ReadsOnlyTheLauncherSpelling) {
  EXPECT_EQ(ActorIndex("actor-0"), 0);
  EXPECT_EQ(ActorIndex("actor-12"), 12);
  for (const char* other :
       {"actor-", "actor-01", "actor--1", "actor-1x", "Actor-1", "learner", ""}) {
    EXPECT_EQ(ActorIndex(other), -1) << other;
  }
}

TEST(LockstepBatchTest, CompleteOnceEveryActorHasItsShare) {
  LockstepBatch batch(/*actors=*/2, /*share=*/2);
  EXPECT_FALSE(batch.complete());
  EXPECT_EQ(batch.Missing(), "actor-0 (0 of 2), actor-1 (0 of 2)");
  EXPECT_EQ(batch.Offer(Id("actor-1", 5, 0)), Verdict::kUse);
  EXPECT_EQ(batch.Offer(Id("actor-1", 5, 1)), Verdict::kUse);
  EXPECT_EQ(batch.Offer(Id("actor-1", 6, 0)), Verdict::kSurplus);  // restarted, played it again
  EXPECT_FALSE(batch.complete());
  EXPECT_EQ(batch.Missing(), "actor-0 (0 of 2)");
  EXPECT_EQ(batch.Offer(Id("actor-2", 1, 0)), Verdict::kNotRunActor);
  EXPECT_EQ(batch.Offer(Id("rogue", 1, 0)), Verdict::kNotRunActor);
  EXPECT_EQ(batch.Offer(Id("actor-0", 1, 7)), Verdict::kUse);
  EXPECT_FALSE(batch.complete());
  EXPECT_EQ(batch.Offer(Id("actor-0", 1, 8)), Verdict::kUse);
  EXPECT_TRUE(batch.complete());
  EXPECT_EQ(batch.Missing(), "");
}

TEST(LockstepBatchTest, OrdersByActorIndexThenIncarnationThenSeq) {
  std::vector<protocol::Episode> episodes(5);
  episodes[0].id = Id("actor-10", 1, 0);
  episodes[1].id = Id("actor-2", 1, 3);
  episodes[2].id = Id("actor-2", 1, 1);
  episodes[3].id = Id("actor-0", 9, 0);
  episodes[4].id = Id("actor-0", 2, 4);
  LockstepBatch::Order(&episodes);
  std::vector<std::string> order;
  for (const auto& e : episodes) {
    order.push_back(e.id.actor_id + "/" + std::to_string(e.id.incarnation) + "/" +
                    std::to_string(e.id.seq));
  }
  // By index, not by string: actor-10 after actor-2.
  EXPECT_THAT(order, ::testing::ElementsAre("actor-0/2/4", "actor-0/9/0", "actor-2/1/1",
                                            "actor-2/1/3", "actor-10/1/0"));
}

}  // namespace
}  // namespace viper::learner
