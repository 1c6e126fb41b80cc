#!/usr/bin/env bash
# ude2 formatting: clang-format 14 (Debian 12's) with the repository's .clang-format, over every tracked
# .h/.cpp/.inc under src/ tests/ bench/ fuzz/ (tests/data/ and generated files left alone).
#   bash scripts/format.sh           rewrite the files in place
#   bash scripts/format.sh --check   change nothing; exit 1 naming each file that is not formatted (with the number of
#                                    lines that would change and the start of its diff), else exit 0
# The version matters: another clang-format major version formats the same .clang-format differently.
set -euo pipefail
cd "$(dirname "$0")/.."

mode=fix
for arg in "$@"; do
  case "$arg" in
    --check) mode=check ;;
    -h|--help) sed -n '2,7p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "error: format.sh: unknown option '$arg' (expected --check)" >&2; exit 2 ;;
  esac
done

clang_format=clang-format-14
if ! command -v "$clang_format" > /dev/null; then
  echo "error: format.sh: $clang_format not found; install the Debian 12 package clang-format-14" \
       "(apt-get install clang-format-14): the formatting is defined by clang-format 14 exactly" >&2
  exit 2
fi
if ! "$clang_format" --version | grep -q 'version 14\.'; then
  echo "error: format.sh: $clang_format is '$("$clang_format" --version)', expected clang-format 14" \
       "(the Debian 12 package clang-format-14)" >&2
  exit 2
fi
if [ ! -f .clang-format ]; then
  echo "error: format.sh: $(pwd)/.clang-format is missing" >&2
  exit 2
fi

# Generated files: formatting them would be undone by their generator.
excluded=(
  src/encoders/unicode_tables.inc  # src/encoders/gen_unicode_tables.py
)

files=()
while IFS= read -r -d '' f; do
  case "$f" in tests/data/*) continue ;; esac
  skip=0
  for e in "${excluded[@]}"; do [ "$f" = "$e" ] && skip=1; done
  # A tracked file deleted in the work tree is not formatted.
  [ "$skip" -eq 0 ] && [ -f "$f" ] && files+=("$f")
done < <(git ls-files -z -- 'src/*.h' 'src/*.cpp' 'src/*.inc' 'tests/*.h' 'tests/*.cpp' 'tests/*.inc' \
                            'bench/*.h' 'bench/*.cpp' 'bench/*.inc' 'fuzz/*.h' 'fuzz/*.cpp' 'fuzz/*.inc')

if [ ${#files[@]} -eq 0 ]; then
  echo "error: format.sh: no tracked .h/.cpp/.inc files under src/ tests/ bench/ fuzz/" >&2
  exit 2
fi
jobs=$(nproc 2> /dev/null || echo 2)

if [ "$mode" = fix ]; then
  printf '%s\0' "${files[@]}" | xargs -0 -n 16 -P "$jobs" "$clang_format" -i --style=file
  echo "format.sh: ${#files[@]} files formatted in place with $("$clang_format" --version | sed 's/.*version //')"
  exit 0
fi

# --check: each file's formatted text goes to a scratch copy of the tree, then is compared with the file.
out=$(mktemp -d "${TMPDIR:-/tmp}/ude2-format.XXXXXX")
trap 'rm -rf "$out"' EXIT
export out clang_format
if ! printf '%s\0' "${files[@]}" | xargs -0 -n 1 -P "$jobs" sh -c \
    'mkdir -p "$out/$(dirname "$1")" && "$clang_format" --style=file "$1" > "$out/$1" || {
       echo "error: format.sh: $clang_format failed on $1" >&2; exit 255; }' sh; then
  exit 2
fi

bad=0
changed_total=0
for f in "${files[@]}"; do
  cmp -s "$f" "$out/$f" && continue
  n=$(diff --unchanged-line-format= --old-line-format='-%L' --new-line-format='+%L' "$f" "$out/$f" | wc -l || true)
  bad=$((bad + 1))
  changed_total=$((changed_total + n))
  echo "$f: not formatted ($n lines would change)"
  diff -U1 --label "a/$f" --label "b/$f" "$f" "$out/$f" | head -n 16 | sed 's/^/    /' || true
done

if [ "$bad" -gt 0 ]; then
  echo "format.sh: $bad of ${#files[@]} files are not formatted ($changed_total lines would change);" \
       "run: bash scripts/format.sh" >&2
  exit 1
fi
echo "${#files[@]} files formatted"
