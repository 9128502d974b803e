#include "agent/prompt.h"

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"

namespace viper::agent {

namespace {
constexpr absl::string_view kGoalTag = "Goal: ";
constexpr absl::string_view kObservationTag = "\nCurrent Observation: ";
}  // namespace

std::vector<std::string> RecentActions(const std::vector<std::string>& history) {
  const size_t n = std::min<size_t>(history.size(), kMaxPastActions);
  return std::vector<std::string>(history.end() - n, history.end());
}

std::string BuildPrompt(absl::string_view goal, absl::string_view description,
                        const std::vector<std::string>& past_actions) {
  const std::vector<std::string> recent = RecentActions(past_actions);
  return absl::StrCat(kGoalTag, goal, kObservationTag, description, "\nPast Actions: ",
                      recent.empty() ? "none" : absl::StrJoin(recent, ", "), "\nNext Action:");
}

TextSpan DescriptionSpan(absl::string_view goal, absl::string_view description) {
  const size_t begin = kGoalTag.size() + goal.size() + kObservationTag.size();
  return {begin, begin + description.size()};
}

}  // namespace viper::agent
