"""The pinned CPU JAX must not hang in jit(vmap(mjx.step)) at batch 64.

jax 0.10.0/0.10.2 hang there on the CPU (all threads waiting, see README
"Versions"); this runs the step in a subprocess so that a hang is a clean
failure after the timeout instead of a stuck CI job.
"""
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import jax, jax.numpy as jnp, mujoco
    from mujoco import mjx
    xml = '''<mujoco><option timestep="0.005"/>
      <worldbody><geom type="plane" size="1 1 0.1"/>
        <body pos="0 0 0.1"><freejoint/><geom type="box" size="0.02 0.02 0.02" mass="0.1"/></body>
        <body pos="0.1 0 0.1"><freejoint/><geom type="sphere" size="0.02" mass="0.1"/></body>
      </worldbody></mujoco>'''
    m = mjx.put_model(mujoco.MjModel.from_xml_string(xml))
    d = mjx.make_data(m)
    batch = jax.vmap(lambda z: d.replace(qpos=d.qpos.at[2].add(z)))(jnp.linspace(0, 0.05, 64))
    def rollout(b):
        return jax.lax.scan(lambda c, _: (jax.vmap(lambda x: mjx.step(m, x))(c), None), b, None, length=20)[0]
    out = jax.jit(rollout)(batch)
    out = jax.jit(rollout)(out)
    z = out.qpos[:, 2]
    assert bool(jnp.all(jnp.isfinite(z))), z
    print("ok", float(z.mean()))
    """
)


def test_vmapped_mjx_step_batch64_finishes():
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().splitlines()[-1].startswith("ok"), proc.stdout[-2000:]
