#!/usr/bin/env python3
"""Lists the longest function bodies in the project's C++ sources (lines from the line holding the
opening brace of a top-level or namespace-level definition to its closing brace).

Usage: tools/code-stats/function_lengths.py [--top N] [ROOT]
A brace scanner, not a parser: it skips comments, string and character literals, and counts a
definition as a `{` at namespace depth whose preceding text ends in `)` (optionally followed by
const/override/noexcept/-> type/initialiser list). Lambdas inside a function count toward it."""
import argparse
import os
import re

SOURCE_DIRS = None  # every folder under ROOT except build outputs and tests
SKIP = {"build", "tests", ".git", ".venv", "runs", "gpu_bundle", "tools"}


def strip_comments_and_literals(text):
    out, i, n = [], 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif text.startswith("/*", i):
            j = text.find("*/", i + 2)
            out.append("\n" * text.count("\n", i, n if j < 0 else j))
            i = n if j < 0 else j + 2
        elif text.startswith('R"', i):
            m = re.match(r'R"([^(]*)\(', text[i:])
            end = text.find(")" + m.group(1) + '"', i) if m else -1
            out.append('""' + "\n" * text.count("\n", i, end))
            i = n if end < 0 else end + len(m.group(1)) + 2
        elif c in "\"'":
            j = i + 1
            while j < n and text[j] != c:
                j += 2 if text[j] == "\\" else 1
            out.append(c + c)
            i = j + 1
        else:
            out.append(c)
            i += 1
    return "".join(out)


def functions(path):
    text = strip_comments_and_literals(open(path, encoding="utf-8").read())
    results, depth, stack, line = [], 0, [], 1
    namespace_depths = set()
    for i, c in enumerate(text):
        if c == "\n":
            line += 1
        elif c == "{":
            head = text[max(0, i - 400):i]
            is_namespace = re.search(r"namespace\s*[\w:]*\s*$", head) or re.search(r'extern\s*""\s*$', head)
            at_scope = depth == 0 or all(d in namespace_depths for d in range(depth))
            is_function = at_scope and not is_namespace and re.search(
                r"\)\s*(const|override|noexcept|final|mutable|\s|->\s*[\w:<>,\s*&]+)*$"
                r"|\)\s*:\s*[^;{}]*$", head)
            if is_namespace:
                namespace_depths.add(depth)
            name = None
            if is_function:
                m = re.search(r"([~\w:]+(?:<[^()]*>)?)\s*\([^;{}]*\)[^;{}()]*$", head)
                name = m.group(1) if m else "?"
            stack.append((name, line))
            depth += 1
        elif c == "}":
            depth -= 1
            namespace_depths.discard(depth)
            if stack:
                name, start = stack.pop()
                if name:
                    results.append((line - start + 1, name, path, start))
    return results


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("root", nargs="?", default=".")
    parser.add_argument("--top", type=int, default=10)
    args = parser.parse_args()
    found = []
    for dirpath, dirnames, filenames in os.walk(args.root):
        rel = os.path.relpath(dirpath, args.root)
        if rel.split(os.sep)[0] in SKIP:
            dirnames[:] = []
            continue
        for f in filenames:
            if f.endswith(".cc"):
                found += functions(os.path.join(dirpath, f))
    found.sort(reverse=True)
    print("| lines | function | file |")
    print("|---:|---|---|")
    for length, name, path, start in found[: args.top]:
        print(f"| {length} | `{name}` | {os.path.relpath(path, args.root)}:{start} |")


if __name__ == "__main__":
    main()
