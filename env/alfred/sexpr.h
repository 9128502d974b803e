// S-expressions as PDDL writes them: atoms and parenthesised lists, `;` comments to line end.
#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace viper::env::alfred {

struct Sexpr {
  std::string atom;  // set for an atom (lowercased, as fast-downward reads PDDL)
  std::vector<Sexpr> items;
  bool is_list = false;

  bool IsAtom(absl::string_view a) const { return !is_list && atom == a; }
  // The first item's atom of a list ("" for atoms and empty lists).
  const std::string& Head() const;
};

// Parses exactly one expression (trailing blanks and comments allowed). Errors name the byte
// offset.
absl::StatusOr<Sexpr> ParseSexpr(absl::string_view text);

}  // namespace viper::env::alfred
