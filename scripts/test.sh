#!/usr/bin/env bash
# Installs what is missing, builds, prepares the reference data and runs every test with ctest.
# Exit code = the first failing step's (ctest's when everything before it passed).
set -euo pipefail
cd "$(dirname "$0")/.."
start=$(date +%s)
scripts/install_deps.sh
scripts/build.sh
python=.venv/bin/python
# The tokenizer vocabularies the project carries, and a check that the fixtures' ids are still
# what Hugging Face's tokenizers and sentencepiece (from the venv) give.
tools/tokenizer-reference/unpack_vocabs.sh build/test_vocabs
"$python" tools/tokenizer-reference/make_fixtures.py build/test_vocabs tests/fixtures/tokenizers --check
# Small random models written by transformers / PEFT and what transformers, PEFT and Captum compute
# on them, for the numerical reference tests (~30 s).
"$python" tools/hf-reference/make_reference.py build/hf_reference build/test_vocabs
"$python" tools/hf-reference/florence2_reference.py build/hf_reference
cd build
ctest --output-on-failure -j "${JOBS:-$(nproc)}" --timeout 900
echo "test.sh: all tests passed in $(( $(date +%s) - start )) s"
