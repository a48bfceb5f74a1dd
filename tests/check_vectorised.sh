#!/usr/bin/env bash
# The filter kernels' hot loops must vectorise. GCC 12 leaves a loop scalar, silently, after
# small changes (a select on combined comparisons, a short-circuit &&): the adaptive kernel ran
# 2-4x slower that way before it was found. Every loop marked `// [vectorised]` in src/filter must
# be reported "loop vectorized", compiled with the filter library's own options (given after
# SOURCE_DIR), in every function it is compiled into; in a function with target clones
# (SHIFTSTACK_CLONES) in each of its AVX2 and AVX-512 clones, which are what runs on such
# machines (the default clone, for CPUs without AVX2, may stay scalar). A loop that vectorised in
# the default clone alone once passed here while the AVX-512 clone ran it scalar.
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
    -c "$SRC/src/filter/$f" -o "$TMP/$f.o" -fdump-tree-vect-details="$TMP/$f.vect"
  # per function and loop line: V (vectorised) or M (missed), one line each
  awk -v f="$f" '
    /^;; Function / { fn = $3 }
    index($0, f ":") && /: optimized: loop vectorized/ { split($0, p, ":"); print fn, p[2], "V" }
    index($0, f ":") && /: missed: couldn.t vectorize loop/ { split($0, p, ":"); print fn, p[2], "M" }
  ' "$TMP/$f.vect" | sort -u > "$TMP/$f.loops"
  lines=$(grep -n '// \[vectorised\]' "$SRC/src/filter/$f" | cut -d: -f1)
  [ -n "$lines" ] || { echo "no loop marked in src/filter/$f"; fail=1; }
  for line in $lines; do
    # the functions the loop is in, and those where it vectorised
    fns=$(awk -v l="$line" '$2 == l { print $1 }' "$TMP/$f.loops" | sort -u)
    ok=$(awk -v l="$line" '$2 == l && $3 == "V" { print $1 }' "$TMP/$f.loops" | sort -u)
    clones=$(echo "$fns" | grep -E '\.(avx2|avx512f)$' || true)
    if [ -n "$clones" ]; then need=$clones; else need=$fns; fi
    bad=$(comm -23 <(echo "$need" | sort -u) <(echo "$ok" | sort -u) | grep . || true)
    if [ -n "$need" ] && [ -z "$bad" ]; then
      echo "vectorised: src/filter/$f:$line"
    else
      echo "NOT VECTORISED: src/filter/$f:$line: $(sed -n "${line}p" "$SRC/src/filter/$f" | xargs)" \
        "(in: ${bad:-no report})"
      fail=1
    fi
  done
done
exit $fail
