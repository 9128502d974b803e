#include "agent/prompt.h"

#include <gtest/gtest.h>

namespace viper::agent {
namespace {

TEST(PromptTest, NoPastActionsSaysNone) {
  EXPECT_EQ(BuildPrompt("put a pot in sink", "You see a sink 1.", {}),
            "Goal: put a pot in sink\nCurrent Observation: You see a sink 1.\nPast Actions: none\nNext Action:");
}

TEST(PromptTest, TwoPastActionsJoinedOldestFirst) {
  EXPECT_EQ(BuildPrompt("g", "d", {"go to sink 1", "take pot 1 from sink 1"}),
            "Goal: g\nCurrent Observation: d\nPast Actions: go to sink 1, take pot 1 from sink 1\nNext Action:");
}

TEST(PromptTest, SevenPastActionsKeepsTheLastFive) {
  const std::vector<std::string> history = {"a1", "a2", "a3", "a4", "a5", "a6", "a7"};
  EXPECT_EQ(BuildPrompt("g", "d", history),
            "Goal: g\nCurrent Observation: d\nPast Actions: a3, a4, a5, a6, a7\nNext Action:");
  EXPECT_EQ(RecentActions(history), (std::vector<std::string>{"a3", "a4", "a5", "a6", "a7"}));
  EXPECT_EQ(RecentActions({"x"}), std::vector<std::string>{"x"});
  EXPECT_TRUE(RecentActions({}).empty());
}

TEST(PromptTest, DescriptionSpanCoversTheDescriptionBytes) {
  const std::string goal = "heat some egg and put it in garbagecan";
  const std::string description = "You arrive at microwave 1. The microwave 1 is closed.";
  for (const auto& past : {std::vector<std::string>{}, std::vector<std::string>{"a", "b", "c", "d", "e", "f"}}) {
    const std::string prompt = BuildPrompt(goal, description, past);
    const TextSpan span = DescriptionSpan(goal, description);
    ASSERT_LE(span.end, prompt.size());
    EXPECT_EQ(prompt.substr(span.begin, span.end - span.begin), description);
  }
  // An empty description is an empty span right after the tag.
  const TextSpan empty = DescriptionSpan("g", "");
  EXPECT_EQ(empty.begin, empty.end);
  EXPECT_EQ(BuildPrompt("g", "", {}).substr(0, empty.begin), "Goal: g\nCurrent Observation: ");
}

}  // namespace
}  // namespace viper::agent
