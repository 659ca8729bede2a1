"""What tracing the evaluation rollout costs, with its two batch axes vmapped nested or as one flat batch.

The rollout (``eval.rollout``) runs ``L`` levels x ``E`` envs.  Batched as ``jax.vmap(jax.vmap(env.step))``,
every primitive of the env step -- physics, renders, event camera, each inside its own ``lax.scan`` -- goes
through two batching passes while JAX traces it; ``rollout._vmap_grid`` (the library's way) reshapes the
``(L, E)`` grid to one ``L * E`` batch and vmaps once.  Both compute the same function (with ``--compile``
the executed actions are compared: equal up to float rounding, as XLA fuses the two programs differently;
a difference above 1e-3 fails the run).  The trace is paid on every start, also when the persistent compilation
cache serves the executable (``eventvla_jax.pipeline.compile_cache``), so it bounds a warm start.

Each row builds a fresh rollout of the ``--suite`` env for a small policy (``--config``'s preset, random
weights, ``--image-size`` px, the wrist camera and the wrist event camera as in obj32) and times
``trace`` and ``lower`` (and XLA with ``--compile``); ``--repeats`` alternate the two modes, median reported.

    python experiments/bench_trace.py                                   # CPU: object suite, 32 px, 2 x 3 envs
    python experiments/bench_trace.py --compile --steps 20              # + XLA and the same-actions check
    python experiments/bench_trace.py --profile                         # + where one (flat) trace goes

``--profile`` traces the flat rollout once more under ``cProfile`` and prints the cumulative seconds of the
rollout's parts (env reset, env step and, inside it, the physics, the renders and the event camera; the
policy call; the degradation) with their share of that trace.  The rows nest (a reset renders too), and the
profiler slows tracing (its total is printed beside the unprofiled median): read the shares, not the seconds.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

MODES = ("nested", "flat")


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="object")
    ap.add_argument("--config", default="tiny", help="experiment preset of the policy (configs.get)")
    ap.add_argument("--image-size", type=int, default=32)
    ap.add_argument("--envs", type=int, default=3, help="envs per level")
    ap.add_argument("--levels", nargs="+", default=["clean", "ll_severe"])
    ap.add_argument("--steps", type=int, default=6, help="control steps of the rollout (its scan length)")
    ap.add_argument("--repeats", type=int, default=2, help="traces per mode, alternating (median)")
    ap.add_argument("--compile", action="store_true", help="also compile, run, and check the actions agree")
    ap.add_argument("--profile", action="store_true", help="also profile one flat trace: its parts' shares")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    for name in ("image_size", "envs", "steps", "repeats"):
        if getattr(a, name) < 1:
            raise SystemExit(f"--{name.replace('_', '-')} must be >= 1")
    from eventvla_jax import degrade
    from eventvla_jax.eval.rollout import check_suites

    try:
        check_suites([a.suite])
        degrade.stack_levels(a.levels)
    except (ValueError, KeyError) as e:
        raise SystemExit(str(e))
    return a


# (part, file suffix, function name): the functions whose cumulative profile time is the part's
PARTS = (
    ("env reset", "eventvla_jax/sim/env.py", "reset"),
    ("env step", "eventvla_jax/sim/env.py", "_step"),
    ("  physics (mjx.step)", "mujoco/mjx/_src/forward.py", "step"),
    ("  renders (traced once per camera: env.Env._render_view)", "eventvla_jax/sim/render.py", "render"),
    ("  event camera (DVS + PREI)", "eventvla_jax/events/source.py", "step"),
    ("policy call", "eventvla_jax/eval/rollout.py", "policy_actions"),
    ("degradation", "eventvla_jax/degrade.py", "apply"),
)


def profile_parts(fn) -> dict:
    """Run ``fn()`` under cProfile: ``{"total_s", "parts": {part: (calls, cumulative s)}}`` for :data:`PARTS`
    (a part's calls are its function's primitive calls, i.e. how often it was traced)."""
    import cProfile
    import pstats
    import time

    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    try:
        fn()
    finally:
        prof.disable()
    total = time.perf_counter() - t0
    stats = pstats.Stats(prof).stats  # (file, line, name) -> (primitive calls, calls, tottime, cumtime, callers)
    out = {}
    for part, suffix, func in PARTS:
        calls, secs = 0, 0.0
        for (path, _, name), (pcalls, _, _, cum, _) in stats.items():
            if name == func and path.replace("\\", "/").endswith(suffix):
                calls, secs = calls + pcalls, secs + cum
        out[part] = (calls, secs)
    return {"total_s": total, "parts": out}


def main(argv=None) -> dict:
    a = parse_args(argv)
    import jax
    from flax import nnx

    import configs
    from eventvla_jax.eval import rollout as R
    from eventvla_jax.model import EventVLAPolicy
    from eventvla_jax.model.language import WordTokenizer
    from eventvla_jax.pipeline.jsonio import write_json_atomic
    from eventvla_jax.sim.env import EnvConfig

    pc = configs.get(a.config).policy.replace(image_size=a.image_size, use_wrist=True, event_camera="wrist")
    env = R.suite_env(a.suite, EnvConfig(image_size=a.image_size, history=pc.history_len, events=True,
                                         render_wrist=True, event_camera="wrist"))
    model = EventVLAPolicy(pc, rngs=nnx.Rngs(0))
    params = nnx.state(model)
    tok = WordTokenizer.from_instructions(sorted(t.instruction for t in env.tasks))
    lv = R.as_levels(a.levels)
    keys = R.episode_keys(0, len(a.levels), a.envs)
    tasks = np.arange(a.envs, dtype=np.int32) % env.num_tasks
    flat = R._vmap_grid
    nested = lambda f: jax.vmap(jax.vmap(f))  # noqa: E731  the alternative: one batching pass per axis
    times = {m: {"trace_s": [], "lower_s": [], "xla_s": []} for m in MODES}
    actions, hlo = {}, {}
    try:
        for r in range(a.repeats):
            for mode in MODES if r % 2 == 0 else MODES[::-1]:
                R._vmap_grid = flat if mode == "flat" else nested
                jax.clear_caches()  # every trace cold, as a fresh process's first (the env's jitted render too)
                ro = R.make_rollout(env, model, R.RolloutConfig(max_steps=a.steps, wait_steps=0,
                                                                record_actions=True), tokenizer=tok)
                t0 = time.perf_counter()
                traced = ro.fn.trace(params, keys, tasks, lv)
                t1 = time.perf_counter()
                lowered = traced.lower()
                t2 = time.perf_counter()
                times[mode]["trace_s"].append(t1 - t0)
                times[mode]["lower_s"].append(t2 - t1)
                hlo[mode] = len(lowered.as_text())
                if a.compile and r == 0:
                    exe = lowered.compile()
                    times[mode]["xla_s"].append(time.perf_counter() - t2)
                    actions[mode] = np.asarray(exe(params, keys, tasks, lv).actions)
                print(f"  {mode}: trace {t1 - t0:.1f} s, lower {t2 - t1:.1f} s", file=sys.stderr, flush=True)
    finally:
        R._vmap_grid = flat
    same, diff = None, None
    if a.compile:
        same = bool(np.array_equal(actions["nested"], actions["flat"]))
        diff = float(np.abs(actions["nested"] - actions["flat"]).max())
        print(f"  executed actions: identical {same}, max |nested - flat| {diff:.3g}", file=sys.stderr)
        if diff > 1e-3:
            raise SystemExit(f"the flat and the nested vmap executed different actions (max diff {diff:.3g})")
    med = {m: {k: (statistics.median(v) if v else None) for k, v in t.items()} for m, t in times.items()}
    parts = None
    if a.profile:
        jax.clear_caches()
        ro = R.make_rollout(env, model, R.RolloutConfig(max_steps=a.steps, wait_steps=0, record_actions=True),
                            tokenizer=tok)
        parts = profile_parts(lambda: ro.fn.trace(params, keys, tasks, lv))
        # a second rollout of the same env (another method, another policy config) in the same process: the
        # env's jitted pieces (its render) are traced already; the alternative, the render unjitted (traced at
        # every call site of every rollout), side by side
        warm, jitted = {}, env._render_jit
        for how in ("jitted render", "plain render"):
            jax.clear_caches()
            if how == "plain render":
                env._render_jit = env._render_view
            try:
                for i in range(2):
                    ro2 = R.make_rollout(env, model, R.RolloutConfig(max_steps=a.steps, wait_steps=0,
                                                                     record_actions=True), tokenizer=tok)
                    t0 = time.perf_counter()
                    ro2.fn.trace(params, keys, tasks, lv)
                    warm.setdefault(how, []).append(time.perf_counter() - t0)
            finally:
                env._render_jit = jitted
        parts["first_second_trace_s"] = warm
    dev = jax.devices()[0].device_kind
    print(f"\n## Tracing the evaluation rollout -- {dev}, jax {jax.__version__}, suite {a.suite}, policy {a.config} "
          f"{a.image_size} px (wrist RGB + wrist events), {len(a.levels)} levels x {a.envs} envs, {a.steps} steps, "
          f"median of {a.repeats}\n")
    print("| batching of (L, E) | trace (s) | lower (s) | XLA (s) | StableHLO (MB) | vs nested (trace) |")
    print("|---|---|---|---|---|---|")
    for m in MODES:
        x = med[m]
        xla = "—" if x["xla_s"] is None else f"{x['xla_s']:.1f}"
        print(f"| {m} | {x['trace_s']:.1f} | {x['lower_s']:.1f} | {xla} | {hlo[m] / 1e6:.2f} | "
              f"{med['nested']['trace_s'] / x['trace_s']:.2f}x |")
    if same is not None:
        print(f"\nExecuted actions ({actions['flat'].size} values): bit-identical {same}, max difference {diff:.3g}.")
    if parts is not None:
        total = parts["total_s"]
        print(f"\nWhere one flat trace goes (cProfile, cumulative; the rows nest): {total:.1f} s profiled, "
              f"{med['flat']['trace_s']:.1f} s unprofiled\n")
        print("| part | calls traced | cumulative (s) | share of the trace |")
        print("|---|---|---|---|")
        for name, (calls, secs) in parts["parts"].items():
            print(f"| {name} | {calls} | {secs:.1f} | {100 * secs / total:.0f} % |")
        print("\nTwo rollouts of one env in one process (as an evaluation traces its methods), unprofiled:\n")
        print("| env render | first rollout trace (s) | second rollout trace (s) |")
        print("|---|---|---|")
        for how, (t1, t2) in parts["first_second_trace_s"].items():
            print(f"| {how}{' (the library)' if how == 'jitted render' else ''} | {t1:.1f} | {t2:.1f} |")
    res = {"settings": {k: v for k, v in vars(a).items()}, "device": dev, "jax": jax.__version__,
           "median": med, "runs": times, "hlo_chars": hlo, "same_actions": same,
           "max_action_diff": diff, "profile": parts}
    if a.json:
        write_json_atomic(a.json, res)
    return res


if __name__ == "__main__":
    main()
