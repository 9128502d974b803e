#include "explain/concepts.h"

#include <algorithm>

#include "absl/container/flat_hash_map.h"
#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "env/catalog.h"

namespace viper::explain {

namespace {

struct Vocabulary {
  // Word sequence (lower case) -> (type, is plural), longest first when matching.
  std::vector<std::pair<std::vector<std::string>, std::pair<std::string, bool>>> names;
};

const Vocabulary& KnownNames() {
  static const Vocabulary* v = [] {
    auto* out = new Vocabulary;
    const env::Catalog& cat = env::Catalog::Get();
    std::vector<std::string> types = {"desk lamp", "floor lamp"};
    for (int i = 0; i < cat.num_object_types(); ++i) types.push_back(cat.object(i).natural);
    for (int i = 0; i < cat.num_receptacle_types(); ++i) types.push_back(cat.receptacle(i).natural);
    std::sort(types.begin(), types.end());
    types.erase(std::unique(types.begin(), types.end()), types.end());
    for (const std::string& t : types) {
      out->names.push_back({absl::StrSplit(t, ' ', absl::SkipEmpty()), {t, false}});
      out->names.push_back({absl::StrSplit(env::PluralNoun(t), ' ', absl::SkipEmpty()), {t, true}});
    }
    std::stable_sort(out->names.begin(), out->names.end(),
                     [](const auto& a, const auto& b) { return a.first.size() > b.first.size(); });
    return out;
  }();
  return *v;
}

std::string Normalise(absl::string_view word) {
  std::string w = absl::AsciiStrToLower(word);
  while (!w.empty() && !absl::ascii_isalnum(static_cast<unsigned char>(w.back()))) w.pop_back();
  return w;
}

int NumberWord(const std::string& w) {
  static const absl::flat_hash_map<std::string, int> numbers = {
      {"one", 1}, {"two", 2}, {"three", 3}, {"four", 4}, {"five", 5}, {"a", 1}, {"an", 1}};
  auto it = numbers.find(w);
  return it == numbers.end() ? 0 : it->second;
}

}  // namespace

std::vector<ConceptMention> FindConcepts(const std::string& caption) {
  const std::vector<ByteSpan> spans = SplitWords(caption);
  std::vector<std::string> words;
  for (const ByteSpan& s : spans)
    words.push_back(Normalise(absl::string_view(caption).substr(s.begin, s.end - s.begin)));
  std::vector<ConceptMention> out;
  size_t i = 0;
  while (i < words.size()) {
    bool matched = false;
    for (const auto& [seq, info] : KnownNames().names) {
      if (i + seq.size() > words.size() || !std::equal(seq.begin(), seq.end(), words.begin() + i))
        continue;
      ConceptMention m;
      m.type = info.first;
      m.first_word = static_cast<int>(i);
      m.num_words = static_cast<int>(seq.size());
      m.span = {spans[i].begin, spans[i + seq.size() - 1].end};
      const int number = i > 0 ? NumberWord(words[i - 1]) : 0;
      m.count = number > 0 ? number : (info.second ? 2 : 1);
      out.push_back(m);
      i += seq.size();
      matched = true;
      break;
    }
    if (!matched) ++i;
  }
  return out;
}

absl::StatusOr<ByteSpan> FindPhrase(const std::string& caption, const std::string& phrase) {
  std::vector<std::string> want;
  for (absl::string_view w : absl::StrSplit(phrase, ' ', absl::SkipEmpty()))
    want.push_back(Normalise(w));
  const std::vector<ByteSpan> spans = SplitWords(caption);
  std::vector<std::string> words;
  for (const ByteSpan& s : spans)
    words.push_back(Normalise(absl::string_view(caption).substr(s.begin, s.end - s.begin)));
  for (size_t i = 0; !want.empty() && i + want.size() <= words.size(); ++i) {
    if (std::equal(want.begin(), want.end(), words.begin() + i))
      return ByteSpan{spans[i].begin, spans[i + want.size() - 1].end};
  }
  return absl::NotFoundError(
      absl::StrCat("concept \"", phrase, "\" is not in the caption \"", caption, "\""));
}

ConceptTruth TruthOf(const env::Frame& frame, const std::string& type) {
  ConceptTruth truth;
  for (size_t i = 0; i < frame.entities.size(); ++i) {
    if (frame.entities[i].type != type) continue;
    truth.visible = true;
    truth.boxes.push_back(frame.entities[i].box);
    cv::Mat m = frame.Mask(i);
    if (truth.mask.empty())
      truth.mask = m.clone();
    else
      cv::bitwise_or(truth.mask, m, truth.mask);
  }
  return truth;
}

}  // namespace viper::explain
