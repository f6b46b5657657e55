#!/usr/bin/env bash
# The GPU job, for the lent device machine (see docs/sweeps.md). Run from the repository root:
#   bash sweeps/gpu.sh [sweep|bench|all] [seconds]      (SPEC=sweeps/other.toml picks another spec)
# Installs the carried wheels (.whl/: mujoco, mujoco-core, mujoco-studio, mujoco-mjx at the release
# pyproject.toml pins, and trimesh; fetch them here with ../shared/tools/device-wheels.sh), then runs sweeps/paper.toml into out/paper (resumable: a
# carried out/paper.tar.gz is unpacked first and the sweep goes on from it) and/or `quadarm bench`,
# stopping the sweep after [seconds] (default 500) so the call ends inside its limit. Everything
# that must come back is written under $OUT: paper.tar.gz (the sweep folder), bench/, logs.
set -uo pipefail
what=${1:-all}
budget=${2:-500}
spec=${SPEC:-sweeps/paper.toml}
name=$(basename "$spec" .toml)
OUT=${OUT:-out/gpu}
mkdir -p "$OUT"
# shellcheck source=sweeps/gpu_env.sh
. sweeps/gpu_env.sh
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/gpu.txt"
python3 -c "import jax; print(jax.__version__, jax.devices())" | tee -a "$OUT/gpu.txt"
if [ "$what" = sweep ] || [ "$what" = all ]; then
  [ -f "out/$name.tar.gz" ] && tar -xzf "out/$name.tar.gz" -C out
  start=$(date +%s)
  timeout --signal=INT -k 40 "$budget" python3 -m mjx_quadarm.cli sweep "$spec" --out "out/$name" --no-progress \
    2>&1 | tee "$OUT/sweep.log"
  echo "sweep call: $(( $(date +%s) - start )) s" | tee -a "$OUT/sweep.log"
  python3 -m mjx_quadarm.cli report "out/$name" 2>&1 | tail -1 | tee -a "$OUT/sweep.log"
  tar -czf "$OUT/$name.tar.gz" -C out "$name"
fi
if [ "$what" = bench ] || [ "$what" = all ]; then
  python3 -m mjx_quadarm.cli bench --out "$OUT/bench" ${BENCH_ARGS:-} 2>&1 | tee "$OUT/bench.log"
fi
