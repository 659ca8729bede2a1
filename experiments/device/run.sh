#!/usr/bin/env bash
# The project's one device script: runs a *campaign* -- a list of run_all runs -- as a chain of short,
# resumable GPU calls.  A campaign is a file experiments/device/campaigns/NAME.txt, one run a line:
#     VARIANT  run_all arguments (--config, --set ...)
# Runs go to runs/NAME/VARIANT.
# A line `@check SCRIPT ARGS` runs a check script once per campaign (e.g. experiments/eval_experts.py, which must
# take --json): its record goes to runs/NAME/checks/ and travels with the export, so a later call skips it; a check
# cut short by the time limit keeps no record (its partial one stays as .part) and runs again in the next call.
# A line `@gate SCRIPT ARGS` is a check whose failure stops the campaign: once it has finished with a nonzero exit
# (e.g. experiments/eval_experts.py --min-rate 0.95: a task's experts below 95 %), this call and every later one
# (the exit travels beside the record, NAME.json.exit) run none of the lines after it; a gate cut short stops this
# call and runs again in the next.
# A line `@seed OTHER` starts a fresh machine from another campaign's committed seed (experiments/device/seeds/
# OTHER.*, e.g. obj32b's: obj32's stages 1-2, params only) instead of this campaign's own, and the first ordinary
# line reuses the seed's run folder (run_all --reuse: its demo records, whose shards regenerate from their seeds,
# and every stage whose settings and inputs are the line's own), so stage-3 variants need no seed of their own.
# Each call:
#   1. installs the carried wheels (source .whl/on_device.sh; see ../shared/device/README.md),
#   2. imports the progress of earlier calls if this machine has none (.carry/NAME.manifest.json), or else the
#      campaign's committed seed if it has one (experiments/device/seeds/NAME.manifest.json: e.g. stages 1-2 of an
#      earlier campaign, params only, so a fresh machine trains only the new stage-3 variants),
#   3. runs the campaign's runs in order under one time budget (LIMIT s, default 540); run_all skips
#      finished stages and resumes a stage from its latest checkpoint, so a cut call loses at most the
#      steps since the last checkpoint; variants with the same demo settings share the first one's demos
#      (hard links, same stage id), and every later variant takes the first one's finished stages whose
#      settings and inputs are its own (run_all --reuse: stages 1-2 are trained once per campaign),
#   4. exports everything but the demo shards (a finished stage's checkpoint with its parameters only) to $OUT (NAME.partNN.tgz, at most 6, + NAME.manifest.json) and
#      appends each run's report to the call's log $OUT/NAME.log: at most the 8 files a call returns.
# On the development machine, after a call: copy the returned files into .carry/ (git-ignored) and call
# again with carry [".whl", ".carry"] until every run prints its report:
#     device run: bash experiments/device/run.sh NAME        carry: [".whl", ".carry"]
#     here:       mkdir -p .carry && cp /work/.device/<files>/NAME.* .carry/
#     here:       python -m eventvla_jax.pipeline.transfer import .carry/NAME.manifest.json runs/NAME
# .carry/ and .whl/ are git-ignored: a fresh development machine has neither (wheels: bash ../shared/device/wheels.sh).
# A call carries at most 64 MiB (the tracked tree, ~30 MiB, + .whl + .carry): after wheels.sh, drop the wheels MJX
# does not import (rm .whl/mujoco_studio-*.whl .whl/glfw-*.whl .whl/pyopengl-*.whl: 29 -> 17 MiB; the viewer's,
# checked with them blocked from import): the tree and .whl then leave ~17 MiB for a chain's .carry (the two-part
# exports of a six-policy run are ~17 MiB); on a machine still warm from the previous call, carry [] (its .whl/,
# runs/NAME and compilation cache are still there: the call goes on from runs/NAME, not from .carry).  Keep only the
# running campaign's files in .carry/ (another campaign's export there is carried too and can push a call over).
# So finish a chain within one session, or keep what it trained: release the finished policies, params only
# (python -m eventvla_jax.pipeline.transfer release runs/NAME/VARIANT results/policies NAME_VARIANT --config tiny
# --set ...), and commit them; any later session evaluates them with run_all --from (on the CPU if need be).
# A line whose arguments hold `--from RELEASE.manifest.json` evaluates a released policy (run_all --from: the
# release's config, stage records and parameters): it shares no demos and reuses no other line's stages.
# STAGES=demos,pretrain_rgb,distill_events,train trains only (evaluate later, e.g. on the CPU after the import);
# STAGES=eval,latency,report (run_all --stages) limits every run to those stages, e.g. to finish the evaluation
# of imported checkpoints without regenerating the demos.
# JAX's persistent compilation cache (.cache/jax) lets the variants of one call share compiled rollouts.
set -u
NAME=${1:?usage: bash experiments/device/run.sh CAMPAIGN}
LIMIT=${LIMIT:-540}
PLAN=experiments/device/campaigns/$NAME.txt
[ -f "$PLAN" ] || { echo "no campaign file $PLAN"; exit 2; }
t0=$(date +%s)
source "${SETUP:-.whl/on_device.sh}"  # SETUP=/dev/null runs it on a machine that has the packages (a CPU smoke test)
set -f  # no globbing from here: campaign lines hold unquoted lists such as run.methods=["a","b"]
{ nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null || echo "no GPU"; } | tee -a "$OUT/$NAME.log"
export JAX_COMPILATION_CACHE_DIR=$PWD/.cache/jax JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=1
ROOT=runs/$NAME
# the campaign's seed: experiments/device/seeds/NAME.*, or another campaign's, named by a line `@seed OTHER`; the
# first ordinary line of a campaign with an @seed line reuses (run_all --reuse) the seed's run folder
SEED=$NAME; seed_dir=""
other=$(sed -n 's/^@seed[[:space:]]\{1,\}\([A-Za-z0-9_.-]\{1,\}\)[[:space:]]*$/\1/p' "$PLAN" | head -n 1)
if [ -n "$other" ]; then
  SEED=$other
  [ -f "experiments/device/seeds/$SEED.manifest.json" ] || { echo "@seed $SEED: no experiments/device/seeds/$SEED.manifest.json"; exit 2; }
  seed_dir=$(python3 -c "import json,sys;fs=json.load(open(sys.argv[1]))['files'];print(sorted({f.split('/')[0] for f in fs})[0])" \
    "experiments/device/seeds/$SEED.manifest.json") || exit 1
fi
if [ ! -d "$ROOT" ] && [ -f ".carry/$NAME.manifest.json" ]; then
  python3 -m eventvla_jax.pipeline.transfer import ".carry/$NAME.manifest.json" "$ROOT" || exit 1
elif [ ! -d "$ROOT" ] && [ -f "experiments/device/seeds/$SEED.manifest.json" ]; then
  # a campaign's committed starting point (e.g. an earlier campaign's stages 1-2, params only): a fresh machine
  # starts from it; the progress of this campaign's own calls (.carry/) takes precedence
  python3 -m eventvla_jax.pipeline.transfer import "experiments/device/seeds/$SEED.manifest.json" "$ROOT" || exit 1
fi
mkdir -p "$ROOT"
first=""
while read -r variant args; do
  case "$variant" in ''|'#'*|@seed) continue ;; esac
  left=$(( LIMIT - ($(date +%s) - t0) - 45 ))  # 45 s kept for the export
  if [ "$left" -lt 30 ]; then echo "[run.sh] out of time before $variant"; break; fi
  if [ "$variant" = "@check" ] || [ "$variant" = "@gate" ]; then  # run once per campaign: JSON to $ROOT/checks/ (exported)
    f="$ROOT/checks/$(printf %s "$args" | md5sum | cut -c1-10).json"
    if [ ! -f "$f" ]; then
      mkdir -p "$ROOT/checks"; echo "[run.sh] check ($left s left): $args" | tee -a "$OUT/$NAME.log"
      # the record is written as $f.part and kept as $f only if the check was not cut short (timeout: 124, killed:
      # 137), so a check that ran out of time runs again in the next call (a partial record travels as .part)
      # shellcheck disable=SC2086
      timeout "$left" python3 $args --json "$f.part" 2>&1 | grep -v -i warp | tee -a "$OUT/$NAME.log"
      rc=${PIPESTATUS[0]}
      if [ "$rc" -ne 124 ] && [ "$rc" -ne 137 ] && [ -f "$f.part" ]; then
        mv "$f.part" "$f"; echo "$rc" > "$f.exit"
      else
        echo "[run.sh] check cut short or without a record (exit $rc): it runs again in the next call" | tee -a "$OUT/$NAME.log"
        if [ "$variant" = "@gate" ]; then echo "[run.sh] gate not passed yet: this call stops here" | tee -a "$OUT/$NAME.log"; break; fi
      fi
    fi
    if [ "$variant" = "@gate" ] && [ -f "$f" ] && [ "$(cat "$f.exit" 2>/dev/null || echo 0)" != 0 ]; then
      echo "[run.sh] gate failed (exit $(cat "$f.exit"), record $f): $args -- the campaign stops here" | tee -a "$OUT/$NAME.log"
      break
    fi
    continue
  fi
  released=""; case " $args " in *" --from "*) released=1 ;; esac  # evaluates a released policy: its own stages
  if [ -z "$released" ] && [ -n "$first" ] && [ -f "$ROOT/$first/demos/done.json" ]; then
    a=$(python3 -c "import json,sys;print(json.load(open(sys.argv[1])).get('id'))" "$ROOT/$first/demos/done.json")
    b=$(python3 -c "import json,sys,os;p=sys.argv[1];print(json.load(open(p)).get('id') if os.path.exists(p) else 'none')" "$ROOT/$variant/demos/done.json")
    if [ "$b" = none ] || [ "$a" = "$b" ]; then  # same demos (or none yet): share the first variant's shards
      mkdir -p "$ROOT/$variant"; rm -rf "$ROOT/$variant/demos"; cp -rl "$ROOT/$first/demos" "$ROOT/$variant/demos"
    fi
  fi
  echo "[run.sh] $variant ($left s left): run_all $args"
  # shellcheck disable=SC2086
  reuse=""; [ -n "$first" ] && [ -z "$released" ] && reuse="--reuse $ROOT/$first"  # the first variant's stages 1-2 (and more) where they match
  if [ -z "$first" ] && [ -z "$released" ] && [ -n "$seed_dir" ] && [ "$seed_dir" != "$variant" ] && [ -d "$ROOT/$seed_dir" ]; then
    reuse="--reuse $ROOT/$seed_dir"  # @seed: the first line takes the seed's finished stages
  fi
  timeout "$left" python3 experiments/run_all.py --out "$ROOT/$variant" $args $reuse ${STAGES:+--stages $STAGES} 2>&1 | grep -v -i warp | tee -a "$OUT/$NAME.log"
  [ -z "$first" ] && [ -z "$released" ] && first=$variant
done < "$PLAN"
python3 -m eventvla_jax.pipeline.transfer export "$ROOT" "$OUT" "$NAME"
for r in "$ROOT"/*/results/report.md; do [ -f "$r" ] && { echo "## $r"; cat "$r"; echo; }; done >> "$OUT/$NAME.log"
echo "[run.sh] call done in $(( $(date +%s) - t0 )) s"
