#!/usr/bin/env bash
# Unpacks the tokenizer vocabularies the project carries (tests/fixtures/tokenizers/vocabs/*.tar.xz)
# into DEST and checks every file against SHA256SUMS there. Skips the work when DEST already holds
# exactly those files. Usage: tools/tokenizer-reference/unpack_vocabs.sh DEST
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
src="$here/../../tests/fixtures/tokenizers/vocabs"
dest="${1:?usage: unpack_vocabs.sh DEST}"
mkdir -p "$dest"
if (cd "$dest" && sha256sum --quiet --status -c "$src/SHA256SUMS") 2>/dev/null; then
  echo "tokenizer vocabularies present in $dest"
  exit 0
fi
for archive in "$src"/*.tar.xz; do
  tar -xJf "$archive" -C "$dest"
done
(cd "$dest" && sha256sum --quiet -c "$src/SHA256SUMS") || {
  echo "unpack_vocabs: files in $dest do not match $src/SHA256SUMS" >&2
  exit 1
}
echo "tokenizer vocabularies unpacked into $dest"
