#!/usr/bin/env bash
# Runs the learning tests for several seeds under other CPUs' float kernels.
#
# A training run's outcome depends on the last bits of the float kernels (AVX-512, AVX2 and plain
# kernels sum in different orders), so a learning test must pass for any seed on any CPU. These
# settings make this machine's torch/MKL use another CPU's kernels:
#   (none)                      this CPU's own kernels (native)
#   ATEN_CPU_CAPABILITY=default plain (non-SIMD) ATen kernels
#   ATEN_CPU_CAPABILITY=avx2    AVX2 ATen kernels (what an AVX2-only CPU runs)
#   MKL_CBWR=COMPATIBLE         MKL's conditional-numerical-reproducibility baseline path
#
# Usage: bash scripts/check_learning_kernels.sh [SEEDS]   (SEEDS as in WELDCELL_LEARNING_SEEDS, default 0-9)
# Prints one line per kernel setting and run; exits non-zero if any run fails.
set -uo pipefail
cd "$(dirname "$0")/.."
seeds="${1:-0-9}"
status=0
for setting in "" "ATEN_CPU_CAPABILITY=default" "ATEN_CPU_CAPABILITY=avx2" "MKL_CBWR=COMPATIBLE"; do
    echo "== kernels: ${setting:-native}, seeds $seeds"
    log=$(mktemp)
    env $setting WELDCELL_LEARNING_SEEDS="$seeds" .venv/bin/python -m pytest -q -p no:cacheprovider -s \
        tests/test_learning.py >"$log" 2>&1 || status=1
    grep -E "^learning test|passed|failed|Error" "$log"
    rm -f "$log"
done
exit $status
