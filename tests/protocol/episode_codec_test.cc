#include "protocol/episode_codec.h"

#include <cmath>
#include <limits>
#include <string>

#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "protocol/weight_chunks.h"
#include "tests/protocol/test_episodes.h"

namespace viper::protocol {
namespace {

using ::testing::HasSubstr;
using testing::MakeEpisode;
using testing::MakeWeightSet;

void ExpectSameEpisode(const Episode& a, const Episode& b) {
  EXPECT_EQ(a.id, b.id);
  EXPECT_EQ(a.policy_version, b.policy_version);
  EXPECT_EQ(a.task_type, b.task_type);
  EXPECT_EQ(a.game, b.game);
  EXPECT_EQ(a.won, b.won);
  ASSERT_EQ(a.steps.size(), b.steps.size());
  for (size_t i = 0; i < a.steps.size(); ++i) {
    const StepRecord& x = a.steps[i];
    const StepRecord& y = b.steps[i];
    EXPECT_EQ(x.goal, y.goal);
    EXPECT_EQ(x.description, y.description);
    EXPECT_EQ(x.past_actions, y.past_actions);
    EXPECT_EQ(x.candidates, y.candidates);
    EXPECT_EQ(x.chosen, y.chosen);
    EXPECT_EQ(x.behaviour_logp, y.behaviour_logp);
    EXPECT_EQ(x.value, y.value);
    EXPECT_EQ(x.reward, y.reward);
    EXPECT_EQ(x.done, y.done);
  }
}

TEST(EpisodeCodecTest, RoundTripsThroughProto) {
  const Episode e = MakeEpisode("actor-7", 123456789012345ULL, 42, 5);
  const v1::Episode p = ToProto(e);
  ExpectSameEpisode(FromProto(p), e);
  v1::Episode wire;
  ASSERT_TRUE(wire.ParseFromString(p.SerializeAsString()));
  ExpectSameEpisode(FromProto(std::move(wire)), e);
}

TEST(EpisodeCodecTest, ValidEpisodePasses) {
  EXPECT_TRUE(ValidateEpisode(MakeEpisode("a", 0, 0, 1)).ok());
  Episode e = MakeEpisode("a", 1, 2, 3);
  e.steps[1].behaviour_logp = 1e-7f;  // rounding of a probability-1 choice
  EXPECT_TRUE(ValidateEpisode(e).ok());
}

// Each case breaks one field of a valid episode and names the text the error must contain.
struct BadCase {
  const char* name;
  std::function<void(Episode&)> mutate;
  const char* message;
};

class EpisodeValidationTest : public ::testing::TestWithParam<BadCase> {};

TEST_P(EpisodeValidationTest, NamesTheField) {
  Episode e = MakeEpisode("actor-1", 1, 1, 4);
  GetParam().mutate(e);
  const absl::Status s = ValidateEpisode(e);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << s;
  EXPECT_THAT(std::string(s.message()), HasSubstr(GetParam().message));
}

const float kNan = std::numeric_limits<float>::quiet_NaN();
const float kInf = std::numeric_limits<float>::infinity();

INSTANTIATE_TEST_SUITE_P(
    Fields, EpisodeValidationTest,
    ::testing::Values(
        BadCase{"EmptyActor", [](Episode& e) { e.id.actor_id = ""; }, "id.actor_id must be 1..64"},
        BadCase{"LongActor", [](Episode& e) { e.id.actor_id = std::string(65, 'a'); },
                "id.actor_id must be 1..64 characters, got 65"},
        BadCase{"SpaceInActor", [](Episode& e) { e.id.actor_id = "a b"; },
                "id.actor_id has character 0x20 at position 1"},
        BadCase{"NegativeVersion", [](Episode& e) { e.policy_version = -1; }, "policy_version"},
        BadCase{"EmptyTaskType", [](Episode& e) { e.task_type = ""; }, "task_type must be 1..64"},
        BadCase{"OddTaskType", [](Episode& e) { e.task_type = "Pick And Place"; },
                "is not a task type name"},
        BadCase{"LongGame", [](Episode& e) { e.game = std::string(257, 'g'); },
                "game is 257 bytes (max 256)"},
        BadCase{"NoSteps", [](Episode& e) { e.steps.clear(); }, "steps has 0 entries"},
        BadCase{"TooManySteps", [](Episode& e) { e = MakeEpisode("a", 1, 1, 1001); },
                "steps has 1001 entries (allowed 1..1000)"},
        BadCase{"LongGoal", [](Episode& e) { e.steps[2].goal = std::string(16385, 'x'); },
                "steps[2].goal is 16385 bytes (max 16384)"},
        BadCase{"LongDescription",
                [](Episode& e) { e.steps[0].description = std::string(16385, 'x'); },
                "steps[0].description is 16385 bytes"},
        BadCase{"TooManyPastActions", [](Episode& e) { e.steps[1].past_actions.assign(6, "look"); },
                "steps[1].past_actions has 6 entries (max 5)"},
        BadCase{"LongPastAction",
                [](Episode& e) { e.steps[1].past_actions[0] = std::string(513, 'x'); },
                "steps[1].past_actions[0] is 513 bytes (max 512)"},
        BadCase{"NoCandidates", [](Episode& e) { e.steps[2].candidates.clear(); },
                "steps[2].candidates has 0 entries (allowed 1..512)"},
        BadCase{"TooManyCandidates", [](Episode& e) { e.steps[0].candidates.assign(513, "look"); },
                "steps[0].candidates has 513 entries"},
        BadCase{"LongCandidate",
                [](Episode& e) { e.steps[3].candidates[1] = std::string(513, 'x'); },
                "steps[3].candidates[1] is 513 bytes (max 512)"},
        BadCase{"EmptyCandidate", [](Episode& e) { e.steps[3].candidates[2] = ""; },
                "steps[3].candidates[2] is empty"},
        BadCase{"ChosenNegative", [](Episode& e) { e.steps[1].chosen = -1; },
                "steps[1].chosen -1 is out of range (0..2)"},
        BadCase{"ChosenTooBig", [](Episode& e) { e.steps[1].chosen = 3; },
                "steps[1].chosen 3 is out of range"},
        BadCase{"LogpNan", [](Episode& e) { e.steps[2].behaviour_logp = kNan; },
                "steps[2].behaviour_logp is not finite"},
        BadCase{"LogpPositive", [](Episode& e) { e.steps[2].behaviour_logp = 0.5f; },
                "steps[2].behaviour_logp is 0.5"},
        BadCase{"ValueInf", [](Episode& e) { e.steps[0].value = kInf; },
                "steps[0].value is not finite"},
        BadCase{"RewardNan", [](Episode& e) { e.steps[3].reward = kNan; },
                "steps[3].reward is not finite"},
        BadCase{"DoneEarly", [](Episode& e) { e.steps[1].done = true; },
                "steps[1].done is true before the last step"},
        BadCase{"NotDoneAtEnd", [](Episode& e) { e.steps[3].done = false; },
                "steps[3].done is false on the last step"}),
    [](const ::testing::TestParamInfo<BadCase>& info) { return info.param.name; });

TEST(WeightChunksTest, SplitsIntoChunksOfAtMostOneMiBAndReassembles) {
  WeightSet set = MakeWeightSet(9, (5 << 20) + 16);  // 5 MiB + 16 bytes
  set.oldest_usable_version = 8;
  const std::vector<v1::WeightsChunk> chunks = SplitWeightSet(set);
  ASSERT_EQ(chunks.size(), 6u + 1u);  // six for the big tensor, one for the bias
  WeightSetAssembler assembler;
  std::optional<WeightSet> out;
  for (size_t i = 0; i < chunks.size(); ++i) {
    EXPECT_LE(chunks[i].data().size(), kMaxWeightsChunkBytes);
    EXPECT_EQ(chunks[i].version_last(), i + 1 == chunks.size());
    absl::StatusOr<std::optional<WeightSet>> r = assembler.Add(v1::WeightsChunk(chunks[i]));
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_EQ(r->has_value(), i + 1 == chunks.size());
    if (r->has_value()) out = std::move(**r);
  }
  ASSERT_TRUE(out.has_value());
  EXPECT_EQ(out->version, 9);
  EXPECT_EQ(out->oldest_usable_version, 8);  // actors pace on it
  ASSERT_EQ(out->tensors.size(), 2u);
  for (size_t t = 0; t < 2; ++t) {
    EXPECT_EQ(out->tensors[t].name, set.tensors[t].name);
    EXPECT_EQ(out->tensors[t].dtype, set.tensors[t].dtype);
    EXPECT_EQ(out->tensors[t].shape, set.tensors[t].shape);
    EXPECT_TRUE(out->tensors[t].bytes == set.tensors[t].bytes);
  }
}

TEST(WeightChunksTest, EmptySetAndEmptyTensorTravel) {
  WeightSet empty;
  empty.version = 3;
  std::vector<v1::WeightsChunk> chunks = SplitWeightSet(empty);
  ASSERT_EQ(chunks.size(), 1u);
  WeightSetAssembler assembler;
  auto r = assembler.Add(std::move(chunks[0]));
  ASSERT_TRUE(r.ok() && r->has_value());
  EXPECT_EQ((*r)->version, 3);
  EXPECT_TRUE((*r)->tensors.empty());

  WeightSet zero;
  zero.version = 4;
  zero.tensors.push_back(WeightTensor{"z", "F32", {0, 8}, ""});
  chunks = SplitWeightSet(zero);
  ASSERT_EQ(chunks.size(), 1u);
  r = assembler.Add(std::move(chunks[0]));
  ASSERT_TRUE(r.ok() && r->has_value());
  EXPECT_EQ((*r)->tensors[0].shape, (std::vector<int64_t>{0, 8}));
}

TEST(WeightChunksTest, OutOfOrderChunkIsDataLoss) {
  const std::vector<v1::WeightsChunk> chunks = SplitWeightSet(MakeWeightSet(1, 3 << 20), 1 << 20);
  ASSERT_GE(chunks.size(), 3u);
  WeightSetAssembler assembler;
  ASSERT_TRUE(assembler.Add(v1::WeightsChunk(chunks[0])).ok());
  auto r = assembler.Add(v1::WeightsChunk(chunks[2]));  // skips chunks[1]
  EXPECT_EQ(r.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_THAT(std::string(r.status().message()), HasSubstr("offset"));
  EXPECT_FALSE(assembler.in_progress());
  // A mid-version chunk cannot start a version; the next full run is accepted again.
  EXPECT_FALSE(assembler.Add(v1::WeightsChunk(chunks[1])).ok());
  std::optional<WeightSet> out;
  for (const v1::WeightsChunk& c : chunks) {
    auto x = assembler.Add(v1::WeightsChunk(c));
    ASSERT_TRUE(x.ok()) << x.status();
    if (x->has_value()) out = std::move(**x);
  }
  EXPECT_TRUE(out.has_value());
}

TEST(WeightChunksTest, ValidateWeightSetNamesTheTensor) {
  WeightSet set = MakeWeightSet(1);
  EXPECT_TRUE(ValidateWeightSet(set).ok());
  set.tensors[1].bytes += "x";
  EXPECT_THAT(std::string(ValidateWeightSet(set).message()),
              HasSubstr("tensors[1] (\"value_head.bias\") has 5 bytes"));
  set = MakeWeightSet(1);
  set.tensors[0].dtype = "F8";
  EXPECT_THAT(std::string(ValidateWeightSet(set).message()), HasSubstr("unknown dtype \"F8\""));
  set = MakeWeightSet(1);
  set.tensors[1].name = set.tensors[0].name;
  EXPECT_THAT(std::string(ValidateWeightSet(set).message()), HasSubstr("repeats a name"));
}

}  // namespace
}  // namespace viper::protocol
