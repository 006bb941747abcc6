#!/usr/bin/env bash
# The `gpu` preset's runs behind assets/tables/ (tables.json), on the device machine, one
# after the other within one device call of $T seconds (carry [".whl"]):
#
#   T=570 bash experiments/gpu_tables.sh standing walking_tune stop_tune
#
# | run | episodes | pushed, from | table (runs/gpu_NAME/params.npz) |
# | --- | --- | --- | --- |
# | standing | 80 | standing, from the hand-tuned table | standing.npz |
# | walking | 300 | walking forward, from the hand-tuned table | walking_and_standing.npz's walking cells |
# | walking_tune | 200 | walking forward, from walking_and_standing.npz at σ 0.1, learning rate 0.02 | robot_previous.npz's walking cells |
# | stop_tune | 75 | standing, STOP cells only (es.learn_ws), from robot_previous.npz | stop_tuned.npz |
# | walking_long | 600 | walking_tune's run taken on to 600 | robot.npz's walking cells |
#
# Then `experiments/merge_tables.py` puts a walking run's cells with a standing table's STOP
# cells (tables.json gives each table's command).
#
# One call holds about 570 s. Measured training rates (one H100 or H200): standing about 3.0
# s an episode, walking 3.2, walking_tune and walking_long 1.9, stop_tune 2.4. So standing
# (~240 s), walking_tune (~380 s) and stop_tune (~180 s) each finish in one call. walking
# (300 episodes, ~1,000 s) and walking_long (600 episodes, ~1,150 s) do not: one call ends
# them at the episode its time reached, exported there, and they reach their tables only
# over two or three calls, each carrying runs/gpu_NAME/ back (unpacked from the last call's
# runs.tgz): a carried run folder goes on from its checkpoint. Nothing is kept in the
# repository.
#
# Inside the call a run still going when its time is up is stopped (its last checkpoint
# stays) and resumed to finish at the episode it reached (`--resume --episodes N`: the
# export, the region, summary.json), for which FINISH seconds are kept back. Writes a log
# per run, a progress line every 30 s and runs.tgz (runs/gpu_NAME/ of each run) under $OUT.
# One run at a time: three runs sharing one H100 ran at 2,400 trials/s in all, where one
# alone runs about 2,660.
set -u
S=$(date +%s)
: "${OUT:?OUT must name a folder for the logs}"
RUNS="standing walking walking_tune stop_tune walking_long"
TUNE=(--set es.sigma=0.1 --set es.learning_rate=0.02)
# Each run's validation (and so its export, the best validated table) comes at its
# checkpoints: every 10 episodes for standing (the preset's), every 5 for the rest.
spec() {   # NAME: sets episodes and flags, or fails for an unknown run
    local every=(--set train.checkpoint_every=5)
    case $1 in
        standing) episodes=80; flags=(); every=() ;;
        walking) episodes=300; flags=(--set env.walk=forward) ;;
        walking_tune|walking_long)
            episodes=$([ "$1" = walking_tune ] && echo 200 || echo 600)
            flags=(--set env.walk=forward
                   --set train.init=assets/tables/walking_and_standing.npz "${TUNE[@]}") ;;
        stop_tune) episodes=75
            flags=(--set train.init=assets/tables/robot_previous.npz
                   --set 'es.learn_ws=["STOP"]' "${TUNE[@]}") ;;
        *) return 1 ;;
    esac
    flags+=("${every[@]}")
}
[ $# -gt 0 ] || { echo "gpu_tables.sh: name the runs ($RUNS)" >&2; exit 2; }
for name in "$@"; do
    spec "$name" || { echo "gpu_tables.sh: no run $name ($RUNS)" >&2; exit 2; }
done
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .whl/*.whl \
    && export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 || exit 2
export JAX_COMPILATION_CACHE_DIR=$PWD/.cache/jax
nvidia-smi -L; python3 -c "import jax; print(jax.__version__, jax.devices())"
T=${T:-570}
FINISH=${FINISH:-120}   # compile, validation and the final region of a run cut short
left() { echo $(( T - ($(date +%s) - S) )); }
mkdir -p runs

# The episode a run folder's checkpoint reached when its summary.json is older (a finish
# is due), else nothing.
finish_due() {
    python3 -c 'import json, sys; from pathlib import Path; from pushrec_jax.learn import checkpoint
d = Path(sys.argv[1]); s = d / "summary.json"
e = checkpoint.check_config(d / "checkpoint.npz", (d / "config.json").read_text())
print(e if not s.is_file() or json.loads(s.read_text())["episodes"] != e else "")' "$1"
}

run() {   # NAME
    local name=$1 dir=runs/gpu_$1 log=$OUT/$1.log episodes flags
    spec "$name"
    local done_at; done_at=$(grep -Eo '"episodes": *[0-9]+' "$dir/summary.json" 2>/dev/null \
        | grep -Eo '[0-9]+$' | head -n 1)
    if [ -n "$done_at" ] && [ "$done_at" -ge "$episodes" ]; then
        echo "$name: finished at episode $done_at before this call, not started"; return
    fi
    local budget=$(( $(left) - FINISH ))
    if [ "$budget" -le 60 ]; then echo "$name: $(left) s left, not started"; return; fi
    local resume=; [ -f "$dir/checkpoint.npz" ] && resume=--resume
    timeout "$budget" python3 experiments/train_es.py --preset gpu --no-progress --json \
        "${flags[@]}" --out "$dir" $resume --episodes "$episodes" > "$log" 2>&1
    echo "$name: rc $? at $(( $(date +%s) - S )) s"
    [ -f "$dir/checkpoint.npz" ] || return
    local reached; reached=$(finish_due "$dir")
    if [ -n "$reached" ] && [ "$(left)" -gt 30 ]; then   # (timeout 0 would never stop)
        timeout "$(left)" python3 experiments/train_es.py --preset gpu --no-progress --json \
            "${flags[@]}" --out "$dir" --resume --episodes "$reached" >> "$log" 2>&1
        echo "$name: finished at episode $reached of $episodes, rc $? at $(( $(date +%s) - S )) s"
    fi
}

( while sleep 30; do
    echo "$(( $(date +%s) - S )) s: $(nvidia-smi --query-gpu=utilization.gpu,memory.used \
        --format=csv,noheader) | $(for f in runs/*/metrics.csv; do [ -f "$f" ] && \
        echo -n "$(basename "$(dirname "$f")") $(tail -n 1 "$f" | cut -d, -f1) "; done)"
  done ) > "$OUT/progress.log" 2>&1 & PROGRESS=$!

for name in "$@"; do run "$name"; done

pkill -P $PROGRESS 2>/dev/null; kill $PROGRESS 2>/dev/null
echo "all done at $(( $(date +%s) - S )) s"
dirs=(); for name in "$@"; do [ -d "runs/gpu_$name" ] && dirs+=("runs/gpu_$name"); done
tar czf "$OUT/runs.tgz" "${dirs[@]}" 2>/dev/null || tar czf "$OUT/runs.tgz" --files-from /dev/null
tail -n 4 "$OUT"/*.log
