"""CPU diagnostic (results/learning/blind_fixed_cpu/README.md): the blind control on the probe's fixed-layout tasks --
stage 3 from the probe's stage-1 checkpoint (its export imported into /tmp/probe_imp/faithful) on the first 10 demos per
task (runs/cpu1/demos: demo seed 0, the same episodes as the probe's first 10)."""
import dataclasses, os, sys, time
import configs
from eventvla_jax.pipeline import overrides as _overrides
from eventvla_jax.pipeline import main_job as run_all
from eventvla_jax.train import stages
sets = ["stages.batch_size=64", "stages.save_every=1000", "stages.log_every=500", "train.num_steps=3000",
        "train.decay_step=2400"]
run, exp = _overrides.apply_overrides(configs.get("tiny", "run"), configs.get("tiny"), sets)
pol = run_all.method_policy(exp, "blind")
exp_m = dataclasses.replace(exp, policy=pol)
out = "/tmp/blindcpu/train_blind"
init = "/tmp/blindcpu/init"
if not os.path.exists(init):
    run_all.transplant_init(exp_m, "/tmp/probe_imp/faithful/pretrain_rgb", None, init)
t = time.time()
res = stages.train_eventvla(exp_m, out, init, None, data_dir="/work/main/runs/cpu1/demos", name="train_blind",
                            resume=os.path.exists(out))
print("trained", res.end_step, "in", time.time() - t, "s")
