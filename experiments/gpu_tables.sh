#!/usr/bin/env bash
# Re-create the learned `gpu` tables on one GPU in one device call (docs/RESULTS.md):
# the visited_only A/B pushed standing (100 episodes each) and the walking-forward run
# (300 episodes, resumable), the three side by side on the one card, for about $T seconds
# (from 500 s; under 500 s the standing pair, under 330 s the visited_only run alone).
#
#   T=570 bash experiments/gpu_tables.sh      # on the device machine, carry [".whl"]
#
# A run still going at T is stopped; its checkpoint and snapshots stay (every 10
# episodes, walking every 5), and the next call goes on with --resume (carry its
# folder). Writes the logs, a progress line every 30 s and runs.tgz (the run folders)
# under $OUT.
set -u
S=$(date +%s)
: "${OUT:?OUT must name a folder for the logs}"
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .whl/*.whl \
    && export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 || exit 2
# Three processes on one card: each allocates what it needs, none preallocates 75 %.
export JAX_COMPILATION_CACHE_DIR=$PWD/.cache/jax XLA_PYTHON_CLIENT_PREALLOCATE=false
nvidia-smi -L; python3 -c "import jax; print(jax.__version__, jax.devices())"
mkdir -p runs
T=${T:-570}
L=$(( T - ($(date +%s) - S) ))
train() { timeout "$L" python3 experiments/train_es.py --preset gpu --no-progress --json "$@"; }
resume() { [ -f "$1/checkpoint.npz" ] && echo --resume; }
P1=
if [ "$T" -ge 330 ]; then   # under 330 s, the visited_only arm alone (about 230 s on an H100)
    train --out runs/gpu_stand_base $(resume runs/gpu_stand_base) > "$OUT/base.log" 2>&1 & P1=$!
fi
train --set es.visited_only=true --out runs/gpu_stand_vis $(resume runs/gpu_stand_vis) \
    > "$OUT/vis.log" 2>&1 & P2=$!
P3=
if [ "$T" -ge 500 ]; then   # a shorter call keeps the card for the standing A/B
    train --set env.walk=forward --set train.checkpoint_every=5 --episodes 300 \
        --out runs/gpu_forward $(resume runs/gpu_forward) > "$OUT/fwd.log" 2>&1 & P3=$!
fi
( while sleep 30; do
    echo "$(( $(date +%s) - S )) s: $(nvidia-smi --query-gpu=utilization.gpu,memory.used \
        --format=csv,noheader) | $(for f in runs/*/metrics.csv; do
        echo -n "$(basename "$(dirname "$f")") $(tail -n 1 "$f" | cut -d, -f1) "; done)"
  done ) > "$OUT/progress.log" 2>&1 & PROGRESS=$!
wait $P1 $P2 $P3
pkill -P $PROGRESS 2>/dev/null; kill $PROGRESS 2>/dev/null
echo "all done at $(( $(date +%s) - S )) s"
tar czf "$OUT/runs.tgz" runs
tail -n 4 "$OUT"/*.log
