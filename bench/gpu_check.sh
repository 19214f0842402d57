#!/usr/bin/env bash
# The prepared GPU check (docs/performance.md "On a GPU"): at most 8 minutes on one GPU.
#
#   here (network):  make gpu-wheels          # wheels of what the GPU image lacks -> .gpu-wheels/
#   there:           bash bench/gpu_check.sh  # (the device tool: carry [".gpu-wheels"])
#
# The GPU machine's image has torch and Lightning but not Hydra, highway-env or gymnasium:
# the script installs what is missing from the wheels brought along (no network there; the
# wheels are this machine's Python's, 3.11: the image's must match),
# drivelab and its plugins without their dependencies, then
#   1. trains TEX-Drive (experiment=tex_drive) for a few hundred steps at scale=small on the
#      GPU (data=synthetic: the step's cost does not depend on the data; the check makes no
#      claim about driving), through `python -m drivelab.train`, bf16-mixed;
#   2. drives one episode per scenario of the suite with that checkpoint (the model on the GPU);
#   3. times windows/s and the plan step at batch 1 and 8 (python -m bench.gpu_check).
# Everything lands in $OUT/gpu_check/ (the device tool's $OUT; outputs/ elsewhere).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-python}
WHEELS=${WHEELS:-.gpu-wheels}
DEST=${OUT:-outputs}/gpu_check
STEPS=${STEPS:-300}
ACCEL=${ACCEL:-gpu}   # a dry run here: ACCEL=cpu STEPS=20 SKIP_INSTALL=1 bash bench/gpu_check.sh
mkdir -p "$DEST"
exec > >(tee "$DEST/gpu_check.log") 2>&1
say() { echo "[gpu_check $(date +%T)] $*"; }
SECONDS=0

say "python $($PY -c 'import sys; print(sys.version.split()[0])'), $($PY -c 'import torch; print(torch.__version__, torch.cuda.get_device_name(0) if torch.cuda.is_available() else "NO CUDA")')"
if [ -z "${SKIP_INSTALL:-}" ]; then
mapfile -t missing < <($PY bench/gpu_deps.py --missing)
if [ "${#missing[@]}" -gt 0 ]; then
  if [ ! -d "$WHEELS" ]; then
    say "missing: ${missing[*]}, and no $WHEELS/ (make gpu-wheels here, then carry it)"; exit 2
  fi
  say "installing from $WHEELS: ${missing[*]}"
  $PY -m pip install -q --no-index --find-links "$WHEELS" "${missing[@]}"
fi
plugins=$(for p in plugins/*/pyproject.toml; do printf -- '-e %s ' "$(dirname "$p")"; done)
$PY -m pip install -q --no-index --no-deps --no-build-isolation -e . $plugins
$PY -m drivelab.plugins > "$DEST/plugins.txt"
say "installed ($SECONDS s)"
fi

RUN="$DEST/train"
$PY -m drivelab.train experiment=tex_drive scale=small data=synthetic logger=csv \
  trainer.accelerator=$ACCEL trainer.precision=bf16-mixed trainer.max_steps="$STEPS" \
  trainer.max_epochs=-1 hydra.run.dir="$RUN"
say "trained $STEPS steps ($SECONDS s)"

$PY -m drivelab.evaluate agent=checkpoint ckpt="$RUN/checkpoints/last.ckpt" episodes=1 \
  workers=1 eval.gifs_per_scenario=0 hydra.run.dir="$DEST/eval"
say "drove one episode per scenario ($SECONDS s)"

$PY -m bench.gpu_check --steps "$STEPS" --out "$DEST/gpu_check.json" $([ "$ACCEL" = cpu ] && echo --allow-cpu)
say "done in $SECONDS s: $DEST"
