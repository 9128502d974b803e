// The reasoning prompt of the VIPER method (METHOD.md): one line per tag, in this order.
#pragma once

#include <string>
#include <vector>

#include "absl/strings/string_view.h"

namespace viper::agent {

inline constexpr int kMaxPastActions = 5;

// "Goal: ...\nCurrent Observation: ...\nPast Actions: a, b\nNext Action:". `past_actions` are
// the most recent actions, oldest first (at most kMaxPastActions are used: the last ones);
// "none" when there are none yet.
std::string BuildPrompt(absl::string_view goal, absl::string_view description,
                        const std::vector<std::string>& past_actions);

// The last kMaxPastActions entries of `history`, oldest first.
std::vector<std::string> RecentActions(const std::vector<std::string>& history);

// Byte range [begin, end) of the description inside BuildPrompt's text, for attributions.
struct TextSpan {
  size_t begin = 0, end = 0;
};
TextSpan DescriptionSpan(absl::string_view goal, absl::string_view description);

}  // namespace viper::agent
