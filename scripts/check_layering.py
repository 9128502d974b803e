#!/usr/bin/env python3
"""Checks the code against the layering in the README's architecture picture.

The picture (between the `layering:begin` and `layering:end` markers in README.md) lists the
modules one layer per line, the top layer first. A module is a folder (or subfolder) with its own
build target. The rules:
  1. A source file may `#include "x/y.h"` from its own module or from a module on a lower line.
  2. Every folder holding C++ sources (outside tests/, tools/ and build outputs) is a module.
  3. A module's folder declares its target, named viper_<path with / as _> (cli: the `viper`
     executable), in its own CMakeLists.txt.
  4. Its sources open only the namespace viper::<top folder> (common: viper), or ones inside it.
Usage: scripts/check_layering.py [ROOT]   (exit 0: all good; 1: violations, each printed)"""
import os
import re
import sys

# Folders that hold C++ but are no module: declarations of a third party's API (see its README).
NOT_MODULES = {"learner/gloo_api"}
SKIP_TOP = {"tests", "tools", "build", ".git", ".venv", "runs", "gpu_bundle", "docs", "deploy", "scripts",
            "configs", "cmake"}
INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"')
NAMESPACE = re.compile(r"^\s*namespace\s+(viper[\w:]*)\s*\{")


def read_layers(root):
    text = open(os.path.join(root, "README.md"), encoding="utf-8").read()
    m = re.search(r"<!-- layering:begin -->(.*?)<!-- layering:end -->", text, re.S)
    if not m:
        sys.exit("check_layering: README.md has no <!-- layering:begin --> ... <!-- layering:end --> block")
    lines = [l for l in m.group(1).splitlines() if l.strip() and not l.strip().startswith("```")]
    layer_of = {}
    for depth, line in enumerate(lines):
        for module in re.findall(r"[a-z_0-9]+(?:/[a-z_0-9]+)*", line.split("#")[0]):
            if module in layer_of:
                sys.exit(f"check_layering: module {module} is listed twice in the README's layering")
            layer_of[module] = len(lines) - 1 - depth  # the bottom line is layer 0
    return layer_of


def source_folders(root):
    for dirpath, dirnames, filenames in os.walk(root):
        rel = os.path.relpath(dirpath, root).replace(os.sep, "/")
        if rel.split("/")[0] in SKIP_TOP or any(rel == n or rel.startswith(n + "/") for n in NOT_MODULES):
            dirnames[:] = []
            continue
        sources = sorted(f for f in filenames if f.endswith((".h", ".cc")))
        if sources and rel != ".":
            yield rel, sources


def module_of_include(path, layer_of):
    folder = path.rsplit("/", 1)[0] if "/" in path else ""
    return folder if folder in layer_of else None


def expected_target(module):
    return "viper" if module == "cli" else "viper_" + module.replace("/", "_")


def expected_namespace(module):
    top = module.split("/")[0]
    return "viper" if top == "common" else f"viper::{top}"


def check(root):
    layer_of = read_layers(root)
    problems = []
    top_folders = {d for d in os.listdir(root) if os.path.isdir(os.path.join(root, d))}
    for module, sources in source_folders(root):
        if module not in layer_of:
            problems.append(f"{module}/: holds C++ sources but is not a module of the README's layering")
            continue
        cmake = os.path.join(root, module, "CMakeLists.txt")
        target = expected_target(module)
        declared = open(cmake, encoding="utf-8").read() if os.path.exists(cmake) else ""
        if not re.search(r"add_(library|executable)\(\s*" + re.escape(target) + r"[\s)]", declared):
            problems.append(f"{module}/CMakeLists.txt: does not declare the module's target {target}")
        namespace = expected_namespace(module)
        for name in sources:
            rel = f"{module}/{name}"
            for number, line in enumerate(open(os.path.join(root, rel), encoding="utf-8"), 1):
                m = INCLUDE.match(line)
                if m:
                    included = m.group(1)
                    dep = module_of_include(included, layer_of)
                    if dep is None:
                        if included.split("/")[0] in top_folders and "/" in included:
                            problems.append(f"{rel}:{number}: includes {included}, which is in no module")
                    elif dep != module and layer_of[dep] >= layer_of[module]:
                        problems.append(
                            f"{rel}:{number}: includes {included}: module {module} (layer {layer_of[module]}) "
                            f"may include only modules below it, and {dep} is on layer {layer_of[dep]}")
                m = NAMESPACE.match(line)
                if m and not (m.group(1) == namespace or m.group(1).startswith(namespace + "::")):
                    problems.append(f"{rel}:{number}: namespace {m.group(1)}; module {module} uses {namespace}")
    for module in layer_of:
        if module != "proto" and not os.path.isdir(os.path.join(root, module)):
            problems.append(f"README layering: module {module} has no folder")
    return problems


def main():
    root = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
    problems = check(root)
    for p in problems:
        print(p)
    if problems:
        print(f"check_layering: {len(problems)} violation(s) of the layering in README.md")
        return 1
    print(f"check_layering: every include, target and namespace follows the layering in README.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
