#!/usr/bin/env bash
# docs/REFERENCE.md tells the truth about the scene keys: every key `granular --help-keys` lists appears there with
# its default, and the page names no key the program does not know.
# Usage: tests/docs_keys.sh path/to/granular
set -uo pipefail
bin=$1
doc="$(cd "$(dirname "$0")" && pwd)/../docs/REFERENCE.md"
fail=0
keys=$("$bin" --help-keys | sed -n 's/^  \([a-z_]*\.[a-z_]*\) = \(.*\)    .*/\1|\2/p')
[[ -n $keys ]] || { echo "FAIL: no keys from --help-keys"; exit 1; }
while IFS='|' read -r key def; do
  grep -qF "| \`$key\` | \`$def\` |" "$doc" || { echo "FAIL: $key (default $def) is not in docs/REFERENCE.md"; fail=1; }
done <<<"$keys"
tick='`'
while read -r key; do
  grep -q "^$key|" <<<"$keys" || { echo "FAIL: docs/REFERENCE.md lists $key, which granular does not know"; fail=1; }
done < <(sed -n "s/^| $tick\([a-z_]*\.[a-z_]*\)$tick | $tick.*/\1/p" "$doc")
[[ $fail -eq 0 ]] && echo "docs/REFERENCE.md: $(wc -l <<<"$keys") keys, all with their defaults"
exit $fail
