#!/usr/bin/env bash
# The whole benchmark on a GPU machine in one call (a few minutes), JSON out:
#   OUT=/some/dir bash bench/gpu.sh        (default OUT: bench-out/)
#   QUICK=1 bash bench/gpu.sh              (a plumbing check anywhere, CPU included: small sizes)
# Runs from the repository root without installing the package (PYTHONPATH=.). The machine needs
# jax with its CUDA plugin, flax, optax, orbax-checkpoint, ml-collections and (for the reference)
# torch; wheels of any that are missing can be carried in .whl/ and are installed from there, e.g.
#   python -m pip download --no-deps -d .whl "ml-collections>=1.1,<1.2"   (pure Python; then carry .whl)
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-bench-out}
mkdir -p "$OUT"
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
if ! python -c "import ml_collections" 2>/dev/null && ls .whl/*.whl >/dev/null 2>&1; then
  python -m pip install --no-deps --no-index .whl/*.whl
fi
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.txt" 2>/dev/null || true
python -c "import jax; print(jax.devices())" | tee -a "$OUT/gpu.txt"
if [ -n "${QUICK:-}" ]; then
  SIZES="--quick --sizes default --batches 1 32 --train-batches 64"; BF16="--quick --sizes default --batches 32 --train-batches 64"
else
  SIZES="--sizes default paper --batches 1 32 256 1024 --train-batches 64 256"; BF16="--sizes default --batches 256 1024 --train-batches 64"
fi
python bench/throughput.py $SIZES --out "$OUT/throughput.json" > /dev/null 2> "$OUT/throughput.log" \
  || { tail -20 "$OUT/throughput.log"; exit 1; }
python bench/throughput.py $BF16 --config.eval.score_dtype=bfloat16 --out "$OUT/throughput-bf16.json" > /dev/null 2> "$OUT/throughput-bf16.log" \
  || tail -20 "$OUT/throughput-bf16.log"
if python -c "import torch; assert torch.cuda.is_available()" 2>/dev/null; then
  python bench/torch_reference.py --device cuda --batches 1 32 256 --out "$OUT/torch.json" > /dev/null \
    2> "$OUT/torch.log" || tail -20 "$OUT/torch.log"
fi
python bench/latency.py --down-dims 16,32 --streams 1 8 > "$OUT/latency.json" || true
cat "$OUT"/throughput.log
