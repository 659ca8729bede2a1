"""CPU diagnostic (results/learning/blind_shift_cpu/README.md): does moving each episode's layout by up to ±5 cm
(run.layout_shift=0.05) make the two `tiny` LIBERO-Object tasks need vision?

1. demos: `run_all --config tiny --stages demos` with the shift, 25 demos per task (demo seed 0) into /tmp/shiftcpu/run;
2. stage 3 of `rgb_only` and of `blind` from the probe's stage-1 checkpoint (imported into /tmp/probe_imp/faithful),
   3,000 steps at batch 64 on those demos;
3. both evaluated at Clean with the same shift, 10 trials per task (eval seed 0): results.md / results.json here.
Every step resumes: run it again after an interruption."""
import dataclasses, os, subprocess, sys, time
ROOT = "/work/main"
import configs
from eventvla_jax.pipeline import overrides as _overrides
from eventvla_jax.eval import cross as eval_cross
from eventvla_jax.pipeline import main_job as run_all
from eventvla_jax.train import stages
from eventvla_jax.train.loop import existing_steps

SHIFT = 0.05
TASKS = ["pick_alphabet_soup_place_basket", "pick_cream_cheese_place_basket"]
WORK, PROBE = "/tmp/shiftcpu", "/tmp/probe_imp/faithful/pretrain_rgb"
HERE = os.path.dirname(os.path.abspath(__file__))
demo_sets = [f"run.layout_shift={SHIFT}", "run.demos_per_task=25", "run.demo_batch=25"]
t = time.time()
subprocess.run([sys.executable, f"{ROOT}/experiments/run_all.py", "--config", "tiny", "--out", f"{WORK}/run",
                "--stages", "demos", "--quiet"] + [a for s in demo_sets for a in ("--set", s)], check=True)
print(f"demos ready ({time.time() - t:.0f} s)", flush=True)
sets = ["stages.batch_size=64", "stages.save_every=1000", "stages.log_every=500", "train.num_steps=3000",
        "train.decay_step=2400"]
run, exp = _overrides.apply_overrides(configs.get("tiny", "run"), configs.get("tiny"), sets)
specs = []
for method, label in (("rgb_only", "RGB only"), ("blind", "Blind")):
    exp_m = dataclasses.replace(exp, policy=run_all.method_policy(exp, method))
    out, init = f"{WORK}/train_{method}", f"{WORK}/init_{method}"
    if 0 not in existing_steps(f"{init}/checkpoints"):
        run_all.transplant_init(exp_m, PROBE, None, init)
    t = time.time()
    res = stages.train_eventvla(exp_m, out, init, None, data_dir=f"{WORK}/run/demos", name=f"train_{method}",
                                resume=os.path.exists(f"{out}/checkpoints"))
    print(f"{method}: trained to step {res.end_step} in {time.time() - t:.0f} s", flush=True)
    specs.append(eval_cross.MethodSpec(*eval_cross.parse_method(f"{label}={out}")))
t = time.time()
rep = eval_cross.evaluate(specs, out_dir=f"{WORK}/eval", suites=["object"], levels=["clean"], trials=10, batch=10,
                          tasks={"object": TASKS}, layout_shift=SHIFT)
print(f"evaluated in {time.time() - t:.0f} s", flush=True)
for k in ("markdown", "json"):
    subprocess.run(["cp", rep[k], HERE], check=True)
print(open(rep["markdown"]).read())
