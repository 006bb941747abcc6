#!/usr/bin/env bash
# Take the `gpu` tables on in one device call (docs/RESULTS.md), one run after the other:
# first the walking-forward run to 300 episodes (the 1.5x walking target), then the
# standing run to 100, then a second walking seed to 300, each for as long as the call's
# $T seconds allow.
#
#   T=570 bash experiments/gpu_tables.sh      # on the device machine, carry [".whl"]
#   T=570 FORWARD_EPISODES=500 bash experiments/gpu_tables.sh   # walking forward on to 500
#   T=570 STAND_EPISODES=80 bash experiments/gpu_tables.sh      # standing left at 80: the
#                                                                 # second walking seed first
#   T=570 TUNE_EPISODES=100 STAND_EPISODES=80 SEED1_EPISODES=0 bash experiments/gpu_tables.sh
#       # only the fine-tune: assets/tables/merged.npz trained on walking pushes at a
#       # smaller step (train.init, session 17)
#   T=570 STAND_TUNE_EPISODES=200 STAND_EPISODES=80 SEED1_EPISODES=0 bash experiments/gpu_tables.sh
#       # the robot's table's STOP cells trained on standing pushes (es.learn_ws, session 20)
#   T=570 STAND_LONG_EPISODES=200 STAND_EPISODES=80 SEED1_EPISODES=0 bash experiments/gpu_tables.sh
#       # the same from the robot's table since session 35, merged_tune_long.npz
#
# Each run goes on from where the repo's experiments/gpu_runs/<name>/ left it (the
# checkpoint, config and metrics of the last device call that got a machine), or from
# runs/<name>/ when that folder is carried and has a checkpoint; a run whose summary.json
# is at its target episodes or past them is skipped (walking forward since session 14). A run
# still going when its time is up is stopped (its checkpoint stays, every 5 episodes) and
# then finished at the episode it reached (`--resume --episodes N`: the export, the
# region, summary.json), for which FINISH seconds are kept back. Writes a log per run, a progress line every
# 30 s and runs.tgz under $OUT; runs.tgz holds runs/<name>/ and the updated
# experiments/gpu_runs/<name>/: unpack it in the repo root and commit the latter.
#
# One run at a time: side by side (session 12, one H100, three runs at 4,096 trials an
# episode) each ran about 800 trials/s, 2,400 in all, where one run alone runs about
# 2,660; so sharing the card gained nothing and left every run unfinished.
set -u
S=$(date +%s)
: "${OUT:?OUT must name a folder for the logs}"
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target /tmp/site .whl/*.whl \
    && export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1 || exit 2
export JAX_COMPILATION_CACHE_DIR=$PWD/.cache/jax
nvidia-smi -L; python3 -c "import jax; print(jax.__version__, jax.devices())"
T=${T:-570}
FINISH=${FINISH:-120}   # compile, validation and the final region of a run cut short
left() { echo $(( T - ($(date +%s) - S) )); }
mkdir -p runs experiments/gpu_runs

# The episode a run folder's checkpoint reached when its summary.json is older (a finish
# is due), else nothing.
finish_due() {
    python3 -c 'import json, sys; from pathlib import Path; from pushrec_jax import checkpoint
d = Path(sys.argv[1]); s = d / "summary.json"
e = checkpoint.check_config(d / "checkpoint.npz", (d / "config.json").read_text())
print(e if not s.is_file() or json.loads(s.read_text())["episodes"] != e else "")' "$1"
}

take_on() {   # NAME EPISODES [train_es.py flags]
    local name=$1 episodes=$2; shift 2
    if [ "$episodes" -le 0 ]; then echo "$name: not asked for (0 episodes)"; return; fi
    local dir=runs/$name kept=experiments/gpu_runs/$name log=$OUT/$name.log
    if [ ! -f "$dir/checkpoint.npz" ] && [ -f "$kept/checkpoint.npz" ]; then
        mkdir -p "$dir" && cp "$kept"/* "$dir"/
    fi
    # A run already finished at its episodes or past them (its kept summary says so) costs
    # no device time.
    local done_at; done_at=$(grep -Eo '"episodes": *[0-9]+' "$dir/summary.json" 2>/dev/null \
        | grep -Eo '[0-9]+$' | head -n 1)
    if [ -n "$done_at" ] && [ "$done_at" -ge "$episodes" ]; then
        echo "$name: finished at episode $done_at before this call, not started"; return
    fi
    local budget=$(( $(left) - FINISH ))
    if [ "$budget" -le 60 ]; then echo "$name: $(left) s left, not started"; return; fi
    local resume=; [ -f "$dir/checkpoint.npz" ] && resume=--resume
    timeout "$budget" python3 experiments/train_es.py --preset gpu --no-progress --json "$@" \
        --out "$dir" $resume --episodes "$episodes" > "$log" 2>&1
    echo "$name: rc $? at $(( $(date +%s) - S )) s"
    if [ -f "$dir/checkpoint.npz" ]; then
        local reached; reached=$(finish_due "$dir")
        if [ -n "$reached" ] && [ "$(left)" -gt 30 ]; then   # (timeout 0 would never stop)
            timeout "$(left)" python3 experiments/train_es.py --preset gpu --no-progress --json \
                "$@" --out "$dir" --resume --episodes "$reached" >> "$log" 2>&1
            echo "$name: finished at episode $reached, rc $? at $(( $(date +%s) - S )) s"
        fi
        mkdir -p "$kept"
        for f in checkpoint.npz config.json metrics.csv metrics.jsonl summary.json; do
            [ -f "$dir/$f" ] && cp "$dir/$f" "$kept/"
        done
    fi
}

( while sleep 30; do
    echo "$(( $(date +%s) - S )) s: $(nvidia-smi --query-gpu=utilization.gpu,memory.used \
        --format=csv,noheader) | $(for f in runs/*/metrics.csv; do [ -f "$f" ] && \
        echo -n "$(basename "$(dirname "$f")") $(tail -n 1 "$f" | cut -d, -f1) "; done)"
  done ) > "$OUT/progress.log" 2>&1 & PROGRESS=$!

take_on gpu_forward "${FORWARD_EPISODES:-300}" --set env.walk=forward --set train.checkpoint_every=5
# The walking table of assets/tables/merged.npz (gpu_forward's, episode 250) trained on at
# half the perturbation and 0.4x the step: a polish of the plateau, not asked for unless
# TUNE_EPISODES is set (session 17).
take_on gpu_forward_tune "${TUNE_EPISODES:-0}" --set env.walk=forward \
    --set train.checkpoint_every=5 --set train.init=assets/tables/merged.npz \
    --set es.sigma=0.1 --set es.learning_rate=0.02
take_on gpu_stand_base "${STAND_EPISODES:-100}"
# The robot's table (assets/tables/merged_tune.npz) trained on standing pushes in its STOP
# cells only (es.learn_ws): its walking cells, and so its walking region, stay as they are,
# and the standing cells learn with the walking cells a capture step hands over to
# (session 20). Not asked for unless STAND_TUNE_EPISODES is set.
take_on gpu_stand_tune "${STAND_TUNE_EPISODES:-0}" --set train.checkpoint_every=5 \
    --set train.init=assets/tables/merged_tune.npz --set 'es.learn_ws=["STOP"]' \
    --set es.sigma=0.1 --set es.learning_rate=0.02
# The same for the robot's table since session 35 (assets/tables/merged_tune_long.npz: the
# walking fine-tune's episode-530 table with merged_tune_stand.npz's STOP cells): its STOP
# cells trained on with its new walking cells. Not asked for unless STAND_LONG_EPISODES is set.
take_on gpu_stand_long "${STAND_LONG_EPISODES:-0}" --set train.checkpoint_every=5 \
    --set train.init=assets/tables/merged_tune_long.npz --set 'es.learn_ws=["STOP"]' \
    --set es.sigma=0.1 --set es.learning_rate=0.02
# A second walking seed (session 15): how wide the spread of 300-episode walking runs is
# (session 9's reached 1.50x the bare walk, session 14's gpu_forward 1.44x).
take_on gpu_forward_s1 "${SEED1_EPISODES:-300}" --set env.walk=forward \
    --set train.checkpoint_every=5 --seed 1

pkill -P $PROGRESS 2>/dev/null; kill $PROGRESS 2>/dev/null
echo "all done at $(( $(date +%s) - S )) s"
tar czf "$OUT/runs.tgz" runs experiments/gpu_runs
tail -n 4 "$OUT"/*.log
