// Concepts of the household world in a caption: the environment's object, receptacle and lamp
// names (singular or plural, multi-word), where they occur, how many are mentioned, and what the
// renderer actually drew of them.
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "env/renderer.h"
#include "explain/localisation/explanation.h"
#include "explain/token_spans.h"

namespace viper::explain {

struct ConceptMention {
  std::string type;    // natural name, e.g. "counter top"
  ByteSpan span;       // the words in the caption (trailing punctuation included)
  int first_word = 0;  // index into SplitWords(caption)
  int num_words = 1;
  int count = 1;  // "two mugs" -> 2; a plural without a number -> 2
};

// Every mention of a known type, in caption order; longer names win ("desk lamp" over "lamp").
std::vector<ConceptMention> FindConcepts(const std::string& caption);

// The byte span of `phrase` (whole words, case-insensitive, trailing punctuation ignored) in
// `caption`; an error quoting both when it is not there.
absl::StatusOr<ByteSpan> FindPhrase(const std::string& caption, const std::string& phrase);

// The drawn entities of `type` in `frame` (boxes and the union of their masks).
ConceptTruth TruthOf(const env::Frame& frame, const std::string& type);

}  // namespace viper::explain
