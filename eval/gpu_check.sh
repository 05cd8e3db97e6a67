#!/usr/bin/env bash
# The GPU benchmarks in one call, for the device tool (an H100/H200 machine when one is lent).
#
#   bash eval/gpu_check.sh            # writes JSON under $OUT (default: ./gpu_results)
#
# Uses the machine's own JAX (with CUDA) and puts this checkout on PYTHONPATH (nothing is installed:
# the device machines cannot download), then runs, in order:
#   1. bench_sampler.py --quick   root sampler timing at 6-15 robots (FLOPs counted with trip counts)
#   2. bench_cbs.py --trials 30   the 15-robot plan_segment latency (goal: <= 20 ms on an H100)
#   3. bench_rollout.py --no-loop vmapped trials per second at 64 and 256 trials (6 robots)
# Every JSON records the device, the load before and after, and compile time apart. Nothing here
# is needed on a CPU machine; the project never depends on a GPU.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="$(realpath -m "${OUT:-gpu_results}")"
mkdir -p "$OUT"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
python -c "import jax, mrrd_jax; print(jax.__version__, jax.devices())" | tee "$OUT/devices.txt"
python -c "import jax, sys; sys.exit(0 if jax.default_backend() == 'gpu' else 1)" || echo "warning: JAX sees no GPU" | tee -a "$OUT/failures.txt"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/nvidia_smi.csv" 2>/dev/null || true
cd eval
python bench_sampler.py --quick --out "$OUT/bench_sampler_gpu.json" > "$OUT/bench_sampler.log" 2>&1 || echo "bench_sampler failed" >> "$OUT/failures.txt"
python bench_cbs.py --trials 30 --out "$OUT/bench_cbs_gpu.json" > "$OUT/bench_cbs.log" 2>&1 || echo "bench_cbs failed" >> "$OUT/failures.txt"
for t in 64 256; do
  python bench_rollout.py --trials "$t" --robots 6 --no-loop --out "$OUT/bench_rollout_gpu_${t}.json" > "$OUT/bench_rollout_${t}.log" 2>&1 || echo "bench_rollout $t failed" >> "$OUT/failures.txt"
done
ls -l "$OUT"
