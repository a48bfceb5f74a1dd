#!/usr/bin/env bash
# The filter kernels' hot loops must vectorise. GCC 12 leaves a loop scalar, silently, after
# small changes (a select on combined comparisons, a short-circuit &&): the adaptive kernel ran
# 2-4x slower that way before it was found. Every loop marked `// [vectorised]` in src/filter must
# be reported "loop vectorized" by -fopt-info-vec-optimized, compiled with the filter library's
# own options (given after SOURCE_DIR).
# Usage: check_vectorised.sh CXX SOURCE_DIR [compile options...]
set -euo pipefail
CXX=$1
SRC=$2
shift 2
if ! "$CXX" -v 2>&1 | grep -q '^gcc version'; then
  echo "skipped: $CXX is not GCC (the reports checked are GCC's)"
  exit 77
fi
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
fail=0
for f in filter.cpp adaptive.cpp coarse.cpp; do
  "$CXX" "$@" -std=c++20 -DSHIFTSTACK_VERSION='"check"' -I"$SRC/src/filter" -I"$SRC/src/core" \
    -c "$SRC/src/filter/$f" -o "$TMP/$f.o" -fopt-info-vec-optimized 2> "$TMP/$f.txt"
  lines=$(grep -n '// \[vectorised\]' "$SRC/src/filter/$f" | cut -d: -f1)
  [ -n "$lines" ] || { echo "no loop marked in src/filter/$f"; fail=1; }
  for line in $lines; do
    if grep -q "$f:$line:[0-9]*: optimized: loop vectorized" "$TMP/$f.txt"; then
      echo "vectorised: src/filter/$f:$line"
    else
      echo "NOT VECTORISED: src/filter/$f:$line: $(sed -n "${line}p" "$SRC/src/filter/$f" | xargs)"
      fail=1
    fi
  done
done
exit $fail
