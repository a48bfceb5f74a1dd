#!/usr/bin/env bash
# Long fuzzing runs of the libFuzzer harnesses (pass reading/validation, passes.json parsing,
# scene files, the filter on one pass file, the filter on any sample values, the camera).
# Usage: scripts/fuzz.sh [SECONDS_EACH]   (default 600). Findings land in build-fuzz/fuzz/.
set -euo pipefail
cd "$(dirname "$0")/.."
SECS=${1:-600}
cmake -S . -B build-fuzz -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_COMPILER=clang++-14 \
  -DSHIFTSTACK_FUZZ=ON -DSHIFTSTACK_BUILD_TESTS=OFF > /dev/null
cmake --build build-fuzz -j2 > /dev/null
for h in fuzz_pass_header fuzz_passes_json fuzz_scene_file fuzz_filter fuzz_pass_values fuzz_camera; do
  mkdir -p "build-fuzz/fuzz/corpus_$h"
  echo "== $h, ${SECS}s"
  "build-fuzz/$h" -max_total_time="$SECS" -max_len=65536 -timeout=20 -print_final_stats=1 \
    -artifact_prefix=build-fuzz/fuzz/ "build-fuzz/fuzz/corpus_$h" "fuzz/corpus/$h" 2>&1 |
    grep -E "stat::number_of_executed_units|stat::peak_rss|ERROR|SUMMARY|Done" || true
  found=$(find build-fuzz/fuzz/ -maxdepth 1 -regextype egrep -regex '.*/(crash|leak|timeout|oom)-.*' -printf '%f\n')
  echo "${found:-no findings}"
done
