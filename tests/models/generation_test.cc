#include "models/generation/generation.h"

#include <cmath>
#include <limits>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace viper::models {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;

// Vocabulary of the fake model: 0 = forced BOS, 1 = pad, 2 = decoder start and EOS (as in BART
// and Florence-2), 3..7 ordinary tokens.
constexpr int64_t kVocab = 8;
constexpr int64_t kPad = 1;
constexpr int64_t kEos = 2;
constexpr float kInf = std::numeric_limits<float>::infinity();

using History = std::vector<int64_t>;
using Ids = std::vector<std::vector<int64_t>>;
// Next-token logits keyed by the row's whole history (decoder start first).
using Table = std::map<History, std::vector<float>>;

// ln p for the listed tokens, the remaining mass spread evenly over the others, so that the
// log-probs the beam search sees are these numbers (up to float rounding).
std::vector<float> Dist(const std::map<int64_t, double>& probs) {
  double listed = 0;
  for (const auto& [tok, p] : probs) listed += p;
  const double rest = (1.0 - listed) / static_cast<double>(kVocab - probs.size());
  std::vector<float> out(kVocab, static_cast<float>(std::log(rest)));
  for (const auto& [tok, p] : probs) out[tok] = static_cast<float>(std::log(p));
  return out;
}

// Raw logits: the listed values, `rest` everywhere else.
std::vector<float> Logits(const std::map<int64_t, float>& values, float rest = 0.0f) {
  std::vector<float> out(kVocab, rest);
  for (const auto& [tok, v] : values) out[tok] = v;
  return out;
}

// Greedy's choice is `tok`; 5 is the runner-up, EOS third.
std::vector<float> Peak(int64_t tok) {
  std::vector<float> out = Logits({{5, 4.0f}, {kEos, 3.0f}});
  out[tok] = 5.0f;
  return out;
}

// A decoder whose logits come from a table per input; rows carry their input and history, so a
// wrong Reorder (or a missing one) changes the logits later rows see.
class FakeStepper : public DecoderStepper {
 public:
  FakeStepper(std::vector<Table> tables, int64_t rows_per_input, std::vector<float> fallback)
      : tables_(std::move(tables)), fallback_(std::move(fallback)) {
    for (size_t i = 0; i < tables_.size(); ++i) {
      for (int64_t r = 0; r < rows_per_input; ++r) rows_.push_back({i, {}});
    }
  }

  int64_t rows() const override { return static_cast<int64_t>(rows_.size()); }

  torch::Tensor Step(const torch::Tensor& last_tokens) override {
    EXPECT_EQ(last_tokens.scalar_type(), torch::kInt64);
    EXPECT_EQ(last_tokens.numel(), rows());
    auto out = torch::empty({rows(), kVocab});
    std::vector<int64_t> now;
    for (int64_t r = 0; r < rows(); ++r) {
      const int64_t tok = last_tokens[r].item<int64_t>();
      now.push_back(tok);
      Row& row = rows_[r];
      row.history.push_back(tok);
      const Table& table = tables_[row.input];
      auto it = table.find(row.history);
      const std::vector<float>& v = it == table.end() ? fallback_ : it->second;
      for (int64_t t = 0; t < kVocab; ++t) out[r][t] = v[t];
    }
    fed.push_back(now);
    return out;
  }

  void Reorder(const torch::Tensor& row_indices) override {
    EXPECT_EQ(row_indices.scalar_type(), torch::kInt64);
    std::vector<int64_t> idx(row_indices.numel());
    for (int64_t i = 0; i < row_indices.numel(); ++i) idx[i] = row_indices[i].item<int64_t>();
    reorders.push_back(idx);
    std::vector<Row> next;
    for (int64_t i : idx) next.push_back(rows_.at(i));
    rows_ = std::move(next);
  }

  int steps() const { return static_cast<int>(fed.size()); }

  Ids fed;       // tokens fed at each Step
  Ids reorders;  // every Reorder's indices

 private:
  struct Row {
    size_t input;
    History history;
  };
  std::vector<Table> tables_;
  std::vector<float> fallback_;
  std::vector<Row> rows_;
};

GenerationOptions Options(int num_beams, int max_new_tokens = 10) {
  GenerationOptions o;
  o.num_beams = num_beams;
  o.max_new_tokens = max_new_tokens;
  o.forced_bos_token_id = -1;
  o.decoder_start_token_id = kEos;
  o.eos_token_id = kEos;
  o.pad_token_id = kPad;
  return o;
}

Ids GenerateOk(FakeStepper& stepper, int64_t batch, const GenerationOptions& o) {
  auto out = Generate(stepper, batch, o);
  EXPECT_TRUE(out.ok()) << out.status();
  if (!out.ok()) return {};
  EXPECT_EQ(out->size(), static_cast<size_t>(batch));
  return *out;
}

// One input; returns its ids.
std::vector<int64_t> RunOne(const Table& table, const GenerationOptions& o,
                            const std::vector<float>& fallback = Dist({{kEos, 0.9}})) {
  FakeStepper stepper({table}, o.num_beams, fallback);
  Ids out = GenerateOk(stepper, 1, o);
  return out.empty() ? std::vector<int64_t>{-1} : out[0];
}

std::vector<float> Row0(const torch::Tensor& t) {
  auto c = t.contiguous();
  return std::vector<float>(c.data_ptr<float>(), c.data_ptr<float>() + c.numel());
}

torch::Tensor Seqs(const Ids& rows) {
  auto out = torch::empty({static_cast<int64_t>(rows.size()), static_cast<int64_t>(rows[0].size())},
                          torch::kInt64);
  for (size_t i = 0; i < rows.size(); ++i) {
    for (size_t j = 0; j < rows[i].size(); ++j) out[i][j] = rows[i][j];
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// Logits processors.

TEST(RepetitionPenaltyTest, DividesPositiveMultipliesNegativeOncePerToken) {
  auto logits = torch::tensor({2.0f, -1.0f, 0.5f, 3.0f, 0.0f, -0.5f}).repeat({2, 1});
  // Row 0 has seen 2, 0 and 1 (twice); row 1 has seen 4 and 5.
  ApplyRepetitionPenalty(logits, Seqs({{2, 0, 1, 1}, {4, 5, 4, 5}}), 2.0);
  EXPECT_THAT(Row0(logits[0]), ElementsAre(1.0f, -2.0f, 0.25f, 3.0f, 0.0f, -0.5f));
  EXPECT_THAT(Row0(logits[1]), ElementsAre(2.0f, -1.0f, 0.5f, 3.0f, 0.0f, -1.0f));
}

TEST(RepetitionPenaltyTest, PenaltyBelowOneRewardsSeenTokens) {
  auto logits = torch::tensor({{2.0f, -1.0f, 1.0f}});
  ApplyRepetitionPenalty(logits, Seqs({{0, 1}}), 0.5);
  EXPECT_THAT(Row0(logits), ElementsAre(4.0f, -0.5f, 1.0f));
}

TEST(NoRepeatNgramTest, BigramsBanExactlyTheCompletingTokens) {
  auto logits = torch::zeros({3, kVocab});
  // Row 0 ends in 5 and saw (5, 6): ban 6. Row 1 ends in 4, never seen before: nothing.
  // Row 2 ends in 2 and saw (2, 2) and (2, 3), the decoder start counting: ban 2 and 3.
  BanRepeatedNgrams(logits, Seqs({{2, 5, 6, 3, 5}, {2, 5, 6, 3, 4}, {2, 2, 3, 4, 2}}), 2);
  auto expected = torch::zeros({3, kVocab});
  expected[0][6] = -kInf;
  expected[2][2] = -kInf;
  expected[2][3] = -kInf;
  EXPECT_TRUE(torch::equal(logits, expected)) << logits;
}

TEST(NoRepeatNgramTest, TrigramsUseTheLastTwoTokensAsPrefix) {
  auto logits = torch::zeros({2, kVocab});
  // Row 0 ends in (5, 6), seen followed by 7 and by 3: ban both. Row 1 ends in (5, 7), never
  // seen (a bigram rule would ban 6, which followed 7).
  BanRepeatedNgrams(logits, Seqs({{2, 5, 6, 7, 5, 6, 3, 5, 6}, {2, 5, 6, 7, 6, 5, 3, 5, 7}}), 3);
  auto expected = torch::zeros({2, kVocab});
  expected[0][7] = -kInf;
  expected[0][3] = -kInf;
  EXPECT_TRUE(torch::equal(logits, expected)) << logits;
}

TEST(NoRepeatNgramTest, ShortRowsAndSizeZeroBanNothing) {
  for (const Ids& rows : {Ids{{2}}, Ids{{2, 5}}, Ids{{2, 5, 2}}}) {
    auto logits = torch::zeros({1, kVocab});
    BanRepeatedNgrams(logits, Seqs(rows), 3);
    EXPECT_TRUE(torch::equal(logits, torch::zeros({1, kVocab}))) << rows[0].size();
  }
  auto logits = torch::zeros({1, kVocab});
  BanRepeatedNgrams(logits, Seqs({{2, 5, 2, 5}}), 0);
  EXPECT_TRUE(torch::equal(logits, torch::zeros({1, kVocab})));
  // The same row with n = 3 does ban: (2, 5) was followed by 2.
  BanRepeatedNgrams(logits, Seqs({{2, 5, 2, 5}}), 3);
  EXPECT_EQ(logits[0][2].item<float>(), -kInf);
  EXPECT_EQ((logits == -kInf).sum().item<int64_t>(), 1);
}

// ---------------------------------------------------------------------------------------------
// Greedy.

TEST(GreedyTest, StopsAtEosAndPadsFinishedRows) {
  Table a = {{{2}, Peak(3)}, {{2, 3}, Peak(kEos)}};
  Table b = {{{2}, Peak(4)}, {{2, 4}, Peak(5)}, {{2, 4, 5}, Peak(6)}, {{2, 4, 5, 6}, Peak(kEos)}};
  // Anything else prefers 7, so a finished row that were not padded would show it.
  FakeStepper stepper({a, b}, 1, Peak(7));
  Ids out = GenerateOk(stepper, 2, Options(1));
  EXPECT_THAT(out, ElementsAre(ElementsAre(3), ElementsAre(4, 5, 6)));
  // Four steps (not max_new_tokens = 10); row 0 is fed pad after its EOS.
  EXPECT_THAT(stepper.fed, ElementsAre(ElementsAre(2, 2), ElementsAre(3, 4), ElementsAre(kEos, 5),
                                       ElementsAre(kPad, 6)));
  EXPECT_TRUE(stepper.reorders.empty());
}

TEST(GreedyTest, StopsAtMaxNewTokens) {
  FakeStepper stepper({Table{}}, 1, Peak(7));
  Ids out = GenerateOk(stepper, 1, Options(1, /*max_new_tokens=*/3));
  EXPECT_THAT(out, ElementsAre(ElementsAre(7, 7, 7)));
  EXPECT_EQ(stepper.steps(), 3);
}

TEST(GreedyTest, RepetitionPenaltyCountsTheDecoderStart) {
  // At the first step EOS (= decoder start, so already seen) leads 2.0 to 1.5.
  Table t = {{{2}, Logits({{kEos, 2.0f}, {3, 1.5f}})}, {{2, 3}, Logits({{kEos, 5.0f}})}};
  GenerationOptions o = Options(1);
  EXPECT_THAT(RunOne(t, o), ElementsAre());
  o.repetition_penalty = 2.0;  // EOS 2.0 -> 1.0 < 1.5
  EXPECT_THAT(RunOne(t, o), ElementsAre(3));
}

TEST(GreedyTest, RepetitionPenaltyActsOnRawLogits) {
  // After [2, 3] the model prefers repeating 3 (2.0) over 4 (1.5). Raw logits with penalty 1.5:
  // 3 -> 1.33 < 1.5, so 4. (On log-probs it would be (2 - 2.88) * 1.5 = -1.33 > -1.38: still 3.)
  Table t = {{{2}, Peak(3)}, {{2, 3}, Logits({{3, 2.0f}, {4, 1.5f}})}};
  GenerationOptions o = Options(1);
  const auto eos = Logits({{kEos, 20.0f}});  // ends even with EOS penalised
  EXPECT_THAT(RunOne(t, o, eos), ElementsAre(3, 3));
  o.repetition_penalty = 1.5;
  EXPECT_THAT(RunOne(t, o, eos), ElementsAre(3, 4));
  // Negative logits are multiplied: -1.0 -> -1.5 < -1.4.
  Table neg = {{{2}, Peak(3)}, {{2, 3}, Logits({{3, -1.0f}, {4, -1.4f}}, -3.0f)}};
  EXPECT_THAT(RunOne(neg, o, eos), ElementsAre(3, 4));
  o.repetition_penalty = 1.0;
  EXPECT_THAT(RunOne(neg, o, eos), ElementsAre(3, 3));
}

TEST(GreedyTest, NoRepeatNgramChangesTheLoop) {
  // The model loops 3 4 3 4 3; 5 is always the runner-up; afterwards it ends.
  Table t = {{{2}, Peak(3)},
             {{2, 3}, Peak(4)},
             {{2, 3, 4}, Peak(3)},
             {{2, 3, 4, 3}, Peak(4)},
             {{2, 3, 4, 3, 4}, Peak(3)}};
  GenerationOptions o = Options(1);
  const auto eos = Peak(kEos);
  EXPECT_THAT(RunOne(t, o, eos), ElementsAre(3, 4, 3, 4, 3));
  o.no_repeat_ngram_size = 2;  // (3, 4) again is banned at the fourth token
  EXPECT_THAT(RunOne(t, o, eos), ElementsAre(3, 4, 3, 5));
  o.no_repeat_ngram_size = 3;  // (3, 4, 3) again is banned at the fifth token
  EXPECT_THAT(RunOne(t, o, eos), ElementsAre(3, 4, 3, 4, 5));
}

TEST(GreedyTest, ForcedBos) {
  // The model rates token 0 far below everything at the first step.
  Table t = {{{2}, Logits({{3, 5.0f}, {0, -100.0f}})},
             {{2, 0}, Peak(4)},
             {{2, 3}, Peak(kEos)},
             {{2, 0, 4}, Peak(kEos)}};
  GenerationOptions o = Options(1);
  EXPECT_THAT(RunOne(t, o, Peak(7)), ElementsAre(3));
  o.forced_bos_token_id = 0;
  EXPECT_THAT(RunOne(t, o, Peak(7)), ElementsAre(0, 4));
}

TEST(GreedyTest, ForcedEosTakesTheLastSlot) {
  GenerationOptions o = Options(1, /*max_new_tokens=*/3);
  o.forced_eos_token_id = kEos;
  FakeStepper stepper({Table{}}, 1, Peak(7));
  EXPECT_THAT(GenerateOk(stepper, 1, o), ElementsAre(ElementsAre(7, 7)));
  EXPECT_EQ(stepper.steps(), 3);
  // With one token allowed, forced EOS overrides forced BOS, as in HF's processor order.
  o.max_new_tokens = 1;
  o.forced_bos_token_id = 0;
  EXPECT_THAT(RunOne(Table{}, o, Peak(7)), ElementsAre());
}

// ---------------------------------------------------------------------------------------------
// Beam search. Scores below are sum of log-probs / generated_len^length_penalty, generated_len
// counting the EOS.

// Greedy takes 3 (p .5) then 5: ln .5 + ln .36 + ln .9 = -1.820 over 3 tokens. Beam search also
// keeps 4 (p .4), whose EOS (p .9) gives -1.022 over 2 tokens.
const Table& BeatsGreedy() {
  static const Table t = {{{2}, Dist({{3, 0.5}, {4, 0.4}})},
                          {{2, 3}, Dist({{5, 0.36}, {6, 0.34}, {kEos, 0.2}})},
                          {{2, 4}, Dist({{kEos, 0.9}})}};
  return t;
}

TEST(BeamTest, FindsWhatGreedyMisses) {
  EXPECT_THAT(RunOne(BeatsGreedy(), Options(1)), ElementsAre(3, 5));
  FakeStepper stepper({BeatsGreedy()}, 2, Dist({{kEos, 0.9}}));
  Ids out = GenerateOk(stepper, 1, Options(2));
  EXPECT_THAT(out, ElementsAre(ElementsAre(4)));
  // Step 1 keeps 3 and 4, both from row 0; step 2 keeps (3, 5) and (3, 6), both from row 0;
  // step 3 finishes both: two hypotheses, early stopping, no further Reorder.
  EXPECT_THAT(stepper.reorders, ElementsAre(ElementsAre(0, 0), ElementsAre(0, 0)));
  EXPECT_EQ(stepper.steps(), 3);
  // Only row 0 is live at the first step, although every row is fed the decoder start.
  EXPECT_THAT(stepper.fed[0], ElementsAre(2, 2));
  EXPECT_THAT(stepper.fed[1], ElementsAre(3, 4));
}

TEST(BeamTest, LengthPenaltyChangesTheWinner) {
  GenerationOptions o = Options(2);
  // [4]: -1.022 / 2^lp; [3, 5]: -1.820 / 3^lp.
  o.length_penalty = 1.0;  // -0.511 vs -0.607
  EXPECT_THAT(RunOne(BeatsGreedy(), o), ElementsAre(4));
  o.length_penalty = 2.0;  // -0.255 vs -0.202
  EXPECT_THAT(RunOne(BeatsGreedy(), o), ElementsAre(3, 5));
  o.length_penalty = 0.0;  // -1.022 vs -1.820
  EXPECT_THAT(RunOne(BeatsGreedy(), o), ElementsAre(4));
}

// A = [3] + EOS: ln .5 + ln .7 = -1.050, length 2. B = [4, 5] + EOS: ln .45 + ln .6 + ln q,
// length 3.
Table TwoLengths(double q) {
  return {{{2}, Dist({{3, 0.5}, {4, 0.45}})},
          {{2, 3}, Dist({{kEos, 0.7}})},
          {{2, 4}, Dist({{5, 0.6}})},
          {{2, 4, 5}, Dist({{kEos, q}})}};
}

TEST(BeamTest, LengthCountsGeneratedTokensWithEosWithoutStart) {
  // q = .85: B = -1.472. Right lengths (2, 3): -0.525 vs -0.491, B. Counting the start too
  // (3, 4): -0.350 vs -0.368 would pick A.
  EXPECT_THAT(RunOne(TwoLengths(0.85), Options(2)), ElementsAre(4, 5));
  // q = .55: B = -1.907. Right lengths: -0.525 vs -0.636, A. Not counting the EOS (1, 2):
  // -1.050 vs -0.954 would pick B.
  EXPECT_THAT(RunOne(TwoLengths(0.55), Options(2)), ElementsAre(3));
}

// After two steps: A = [3] + EOS, -1.050 over 2; the open beam [4, 5] has ln .45 + ln r over 2
// generated tokens.
Table OpenBeam(double r) {
  return {
      {{2}, Dist({{3, 0.5}, {4, 0.45}})}, {{2, 3}, Dist({{kEos, 0.7}})}, {{2, 4}, Dist({{5, r}})}};
}

TEST(BeamTest, OpenBeamsAtMaxNewTokensBecomeHypotheses) {
  // r = .8: open beam -1.022 / 2 = -0.511 beats A's -0.525.
  EXPECT_THAT(RunOne(OpenBeam(0.8), Options(2, /*max_new_tokens=*/2)), ElementsAre(4, 5));
  // r = .6: open beam -1.309 / 2 = -0.655 loses to A (dividing by 3, as older transformers
  // did, would give -0.436 and win).
  EXPECT_THAT(RunOne(OpenBeam(0.6), Options(2, /*max_new_tokens=*/2)), ElementsAre(3));
  // Nothing finished at all: the best open beam.
  EXPECT_THAT(RunOne(OpenBeam(0.8), Options(2, /*max_new_tokens=*/1)), ElementsAre(3));
}

TEST(BeamTest, ForcedEosEndsOpenBeamsAtTheLastStep) {
  // max_new_tokens = 2 with EOS forced at step 2: [3] (-0.693 / 2) beats [4] (-0.799 / 2); the
  // open beam [4, 5] of the previous test never gets its second token.
  GenerationOptions o = Options(2, /*max_new_tokens=*/2);
  o.forced_eos_token_id = kEos;
  FakeStepper stepper({OpenBeam(0.8)}, 2, Dist({{kEos, 0.9}}));
  EXPECT_THAT(GenerateOk(stepper, 1, o), ElementsAre(ElementsAre(3)));
  EXPECT_EQ(stepper.steps(), 2);
  o.forced_eos_token_id = -1;
  EXPECT_THAT(RunOne(OpenBeam(0.8), o), ElementsAre(4, 5));
}

TEST(BeamTest, EarlyStoppingStopsOnceNumBeamsAreFinished) {
  // Step 2 finishes [4] (-1.309 / 2 = -0.655) and [3] (-1.386 / 2 = -0.693) while [3, 5]
  // (-1.492 so far) would end at -1.502 / 3 = -0.501.
  Table t = {{{2}, Dist({{3, 0.5}, {4, 0.45}})},
             {{2, 3}, Dist({{kEos, 0.5}, {5, 0.45}})},
             {{2, 4}, Dist({{kEos, 0.6}, {6, 0.35}})},
             {{2, 3, 5}, Dist({{kEos, 0.99}})},
             {{2, 4, 6}, Dist({{kEos, 0.99}})}};
  GenerationOptions o = Options(2);
  {
    FakeStepper stepper({t}, 2, Dist({{kEos, 0.9}}));
    EXPECT_THAT(GenerateOk(stepper, 1, o), ElementsAre(ElementsAre(4)));
    EXPECT_EQ(stepper.steps(), 2);
  }
  // HF's early_stopping=False heuristic keeps going while the best open beam, normalised at
  // the current length, beats the worst kept hypothesis: it stops after step 4.
  o.early_stopping = false;
  FakeStepper stepper({t}, 2, Dist({{kEos, 0.9}}));
  EXPECT_THAT(GenerateOk(stepper, 1, o), ElementsAre(ElementsAre(3, 5)));
  EXPECT_EQ(stepper.steps(), 4);
}

TEST(BeamTest, EarlyStoppingFalseStopsWhenNoOpenBeamCanWin) {
  // Step 2 finishes [3] (-0.798 / 2 = -0.399). Step 3's best candidate is the EOS of [4, 5]
  // (-1.533 / 3 = -0.511), which becomes the worst kept hypothesis; the best open score
  // normalised at the current length (-1.533 / 3) cannot beat it, so HF stops right there.
  Table t = {{{2}, Dist({{3, 0.5}, {4, 0.45}})},
             {{2, 3}, Dist({{kEos, 0.9}})},
             {{2, 4}, Dist({{5, 0.8}})},
             {{2, 4, 5}, Dist({{kEos, 0.6}})}};
  GenerationOptions o = Options(2);
  o.early_stopping = false;
  FakeStepper stepper({t}, 2, Dist({{kEos, 0.9}}));
  EXPECT_THAT(GenerateOk(stepper, 1, o), ElementsAre(ElementsAre(3)));
  EXPECT_EQ(stepper.steps(), 3);
}

TEST(BeamTest, EosOutsideTopNumBeamsIsNotAHypothesis) {
  // Step 2 ranks: EOS after [3] (-1.386), [3, 5] (-1.492), EOS after [4] (-1.715), [4, 6]
  // (-1.849). The second EOS is rank 2 >= num_beams: dropped, so search goes on and [3, 5] ends
  // at -1.502 / 3 = -0.501, beating [3] (-0.693). Keeping [4] would stop at step 2 with [3].
  Table t = {{{2}, Dist({{3, 0.5}, {4, 0.45}})},
             {{2, 3}, Dist({{kEos, 0.5}, {5, 0.45}})},
             {{2, 4}, Dist({{kEos, 0.4}, {6, 0.35}})},
             {{2, 3, 5}, Dist({{kEos, 0.99}})}};
  FakeStepper stepper({t}, 2, Dist({{kEos, 0.9}}));
  EXPECT_THAT(GenerateOk(stepper, 1, Options(2)), ElementsAre(ElementsAre(3, 5)));
  EXPECT_EQ(stepper.steps(), 3);
}

// Step 2 swaps the beams: (4, 6) from row 1 first, (3, 5) from row 0 second. Step 3 keeps
// (4, 6, 7) and (4, 6, 5), both from row 0. Step 4 swaps again: (4, 6, 5, 3) from row 1 beats
// (4, 6, 7, 3) from row 0. Step 5 ends both.
const Table& Swaps() {
  static const Table t = {
      {{2}, Dist({{3, 0.5}, {4, 0.4}})},     {{2, 3}, Dist({{5, 0.3}})},
      {{2, 4}, Dist({{6, 0.7}, {7, 0.25}})}, {{2, 4, 6}, Dist({{7, 0.6}, {5, 0.35}})},
      {{2, 3, 5}, Dist({{kEos, 0.5}})},      {{2, 4, 6, 7}, Dist({{3, 0.3}})},
      {{2, 4, 6, 5}, Dist({{3, 0.9}})}};
  return t;
}

TEST(BeamTest, ReorderGetsTheSurvivingRows) {
  FakeStepper stepper({Swaps()}, 2, Dist({{kEos, 0.9}}));
  EXPECT_THAT(GenerateOk(stepper, 1, Options(2)), ElementsAre(ElementsAre(4, 6, 5, 3)));
  EXPECT_THAT(stepper.reorders, ElementsAre(ElementsAre(0, 0), ElementsAre(1, 0), ElementsAre(0, 0),
                                            ElementsAre(1, 0)));
  EXPECT_EQ(stepper.steps(), 5);
  EXPECT_THAT(stepper.fed[2], ElementsAre(6, 5));
  EXPECT_THAT(stepper.fed[3], ElementsAre(7, 5));
  EXPECT_THAT(stepper.fed[4], ElementsAre(3, 3));
}

TEST(BeamTest, ForcedBos) {
  Table t = {{{2}, Dist({{3, 0.9}, {0, 0.001}})},
             {{2, 0}, Dist({{4, 0.6}, {5, 0.3}})},
             {{2, 3}, Dist({{kEos, 0.9}})},
             {{2, 0, 4}, Dist({{kEos, 0.9}})}};
  GenerationOptions o = Options(3);
  EXPECT_THAT(RunOne(t, o), ElementsAre(3));
  o.forced_bos_token_id = 0;
  EXPECT_THAT(RunOne(t, o), ElementsAre(0, 4));
}

TEST(BeamTest, RepetitionPenaltyActsOnLogProbs) {
  // As HF's beam search: log_softmax first, then the processors. Raw logits at the start:
  // EOS 4.0 (already seen: it is the decoder start), 3 2.5, 4 0.5, others 0; log-probs -0.296,
  // -1.796, -3.796, -4.296. Penalty 1.6 on log-probs: EOS -0.474, so the empty sequence
  // (-0.474 / 1) beats [3] (-1.796 / 2). On raw logits EOS would become 2.5 and [3] would win.
  Table t = {{{2}, Logits({{kEos, 4.0f}, {3, 2.5f}, {4, 0.5f}})}};
  GenerationOptions o = Options(2);
  o.repetition_penalty = 1.6;
  EXPECT_THAT(RunOne(t, o, Logits({{kEos, 20.0f}})), ElementsAre());

  // Seen-token penalty changing the winner: [3, 3] (ln .5 + ln .5) beats [4, 5] (ln .45 + ln
  // .45) until the repeated 3 costs 1.6 ln .5.
  Table rep = {{{2}, Dist({{3, 0.5}, {4, 0.45}})},
               {{2, 3}, Dist({{3, 0.5}})},
               {{2, 4}, Dist({{5, 0.45}})},
               {{2, 3, 3}, Dist({{kEos, 0.99}})},
               {{2, 4, 5}, Dist({{kEos, 0.99}})}};
  o.repetition_penalty = 1.0;
  EXPECT_THAT(RunOne(rep, o), ElementsAre(3, 3));
  o.repetition_penalty = 1.6;
  EXPECT_THAT(RunOne(rep, o), ElementsAre(4, 5));
}

TEST(BeamTest, NoRepeatNgramBansInsideBeams) {
  // [3, 5, 3, 5] (-1.136 / 5 = -0.227) beats [4, 6] (-1.597 / 3 = -0.532) unless the second
  // (3, 5) is banned. Open rows fall back to 7, so stray beams do not end early.
  Table t = {{{2}, Dist({{3, 0.5}, {4, 0.45}})},      {{2, 3}, Dist({{5, 0.9}})},
             {{2, 3, 5}, Dist({{3, 0.8}})},           {{2, 3, 5, 3}, Dist({{5, 0.9}})},
             {{2, 3, 5, 3, 5}, Dist({{kEos, 0.99}})}, {{2, 4}, Dist({{6, 0.5}})},
             {{2, 4, 6}, Dist({{kEos, 0.9}})}};
  const auto fallback = Dist({{7, 0.9}});
  GenerationOptions o = Options(2);
  EXPECT_THAT(RunOne(t, o, fallback), ElementsAre(3, 5, 3, 5));
  o.no_repeat_ngram_size = 3;  // (5, 3, 5) is new: no change
  EXPECT_THAT(RunOne(t, o, fallback), ElementsAre(3, 5, 3, 5));
  o.no_repeat_ngram_size = 2;
  EXPECT_THAT(RunOne(t, o, fallback), ElementsAre(4, 6));
}

// ---------------------------------------------------------------------------------------------
// Batching.

TEST(BatchTest, TwoInputsMatchEachAlone) {
  for (int beams : {1, 2}) {
    SCOPED_TRACE(beams);
    const GenerationOptions o = Options(beams);
    const auto fallback = Dist({{kEos, 0.9}});
    FakeStepper both({Swaps(), BeatsGreedy()}, beams, fallback);
    Ids together = GenerateOk(both, 2, o);
    ASSERT_EQ(together.size(), 2u);
    EXPECT_EQ(together[0], RunOne(Swaps(), o, fallback));
    EXPECT_EQ(together[1], RunOne(BeatsGreedy(), o, fallback));
    if (beams == 2) {
      EXPECT_THAT(together, ElementsAre(ElementsAre(4, 6, 5, 3), ElementsAre(4)));
      // Input 1 (rows 2, 3) is done after step 3; from step 4 on its rows stay in place and
      // their next tokens are pad.
      EXPECT_THAT(both.reorders, ElementsAre(ElementsAre(0, 0, 2, 2), ElementsAre(1, 0, 2, 2),
                                             ElementsAre(0, 0, 2, 2), ElementsAre(1, 0, 2, 3)));
      EXPECT_THAT(both.fed[4], ElementsAre(3, 3, kPad, kPad));
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Validation.

TEST(ValidationTest, RejectsBadOptions) {
  EXPECT_TRUE(GenerationOptions().Validate().ok());
  struct Case {
    GenerationOptions options;
    std::string field;
  };
  std::vector<Case> cases;
  cases.push_back({Options(0), "num_beams"});
  cases.push_back({Options(1, 0), "max_new_tokens"});
  for (double p : {0.0, -1.0}) {
    GenerationOptions o = Options(1);
    o.repetition_penalty = p;
    cases.push_back({o, "repetition_penalty"});
  }
  {
    GenerationOptions o = Options(1);
    o.no_repeat_ngram_size = -1;
    cases.push_back({o, "no_repeat_ngram_size"});
  }
  {
    GenerationOptions o = Options(1);
    o.pad_token_id = -1;
    cases.push_back({o, "pad_token_id"});
  }
  for (const Case& c : cases) {
    EXPECT_EQ(c.options.Validate().code(), absl::StatusCode::kInvalidArgument) << c.field;
    FakeStepper stepper({Table{}}, 1, Peak(kEos));
    auto out = Generate(stepper, 1, c.options);
    ASSERT_FALSE(out.ok()) << c.field;
    EXPECT_EQ(out.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_THAT(std::string(out.status().message()), HasSubstr(c.field));
    EXPECT_EQ(stepper.steps(), 0);
  }
}

TEST(ValidationTest, RejectsStepperRowMismatchAndBadBatch) {
  FakeStepper three({Table{}, Table{}, Table{}}, 1, Peak(kEos));
  auto out = Generate(three, 2, Options(2));  // wants 2 x 2 = 4 rows
  ASSERT_FALSE(out.ok());
  EXPECT_EQ(out.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(out.status().message()), HasSubstr("rows"));
  EXPECT_EQ(three.steps(), 0);

  out = Generate(three, 0, Options(1));
  ASSERT_FALSE(out.ok());
  EXPECT_EQ(out.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(out.status().message()), HasSubstr("batch"));
}

TEST(ValidationTest, RejectsTokenIdsOutsideVocabulary) {
  for (int which = 0; which < 5; ++which) {
    GenerationOptions o = Options(2);
    int64_t* ids[] = {&o.forced_bos_token_id, &o.forced_eos_token_id, &o.pad_token_id,
                      &o.eos_token_id, &o.decoder_start_token_id};
    *ids[which] = kVocab;
    FakeStepper stepper({Table{}}, 2, Peak(kEos));
    auto out = Generate(stepper, 1, o);
    ASSERT_FALSE(out.ok()) << which;
    EXPECT_EQ(out.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_THAT(std::string(out.status().message()), HasSubstr("outside the vocabulary"));
  }
  GenerationOptions o = Options(1);
  o.forced_eos_token_id = -2;
  EXPECT_EQ(o.Validate().code(), absl::StatusCode::kInvalidArgument);
}

// A stepper whose logits have the wrong number of rows.
class WrongShapeStepper : public DecoderStepper {
 public:
  int64_t rows() const override { return 2; }
  torch::Tensor Step(const torch::Tensor&) override { return torch::zeros({3, kVocab}); }
  void Reorder(const torch::Tensor&) override {}
};

TEST(ValidationTest, ReportsBadStepperOutput) {
  WrongShapeStepper stepper;
  for (int beams : {1, 2}) {
    auto out = Generate(stepper, 2 / beams, Options(beams));
    ASSERT_FALSE(out.ok());
    EXPECT_EQ(out.status().code(), absl::StatusCode::kInternal);
    EXPECT_THAT(std::string(out.status().message()), HasSubstr("[3, 8]"));
  }
}

}  // namespace
}  // namespace viper::models
