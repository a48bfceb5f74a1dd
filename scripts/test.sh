#!/usr/bin/env bash
# The whole test suite, as CI runs it (.ci/run, via the README's test command):
#  1. libFuzzer harnesses (clang-14, ASan + UBSan), short seeded runs;
#  2. every test under AddressSanitizer + UndefinedBehaviorSanitizer (GCC);
#  3. every test on the Release build (its ctest summary is the closing line).
set -euo pipefail
cd "$(dirname "$0")/.."

cmake -S . -B build-fuzz -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_COMPILER=clang++-14 \
  -DSHIFTSTACK_FUZZ=ON -DSHIFTSTACK_BUILD_TESTS=OFF
cmake --build build-fuzz -j2
ctest --test-dir build-fuzz --output-on-failure

cmake -S . -B build-asan -DCMAKE_BUILD_TYPE=RelWithDebInfo -DSHIFTSTACK_SANITIZE=address,undefined
cmake --build build-asan -j2
ctest --test-dir build-asan --output-on-failure

cmake -S . -B build -DCMAKE_BUILD_TYPE=Release
cmake --build build -j2
ctest --test-dir build --output-on-failure
