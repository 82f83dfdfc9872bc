"""The agents' subproblems spread over devices (solver.agent_devices, `jax.shard_map` over the
agent axis): the same plan as on one device, and clear errors for settings that cannot hold.

The sharded solve runs in a subprocess with 4 forced host devices (XLA_FLAGS), since the
device count is fixed when JAX starts."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import CONFIGS, ROOT

import jaxadmm
from jaxadmm.app import batch
from jaxadmm.app.config import ConfigError

# 8 double integrators (no config has them): two per device; a short solve suffices, since
# the sharded and unsharded programs must agree at every outer iteration
TEAM = {
    ("problem", "num_agents"): 8,
    ("solver", "max_outer_iterations"): 12,
    ("solver", "penalty_hold_iterations"): 4,
}
FIELDS = ("load_states", "load_controls", "agent_states", "agent_controls")

SCRIPT = """
import json, sys
import numpy as np
import jax
import jaxadmm
assert len(jax.devices()) == 4, jax.devices()
overrides = {{tuple(k.split(".")): v for k, v in json.loads(sys.argv[2]).items()}}
out = {{}}
for k in (1, 4):
    cfg = jaxadmm.load_config(sys.argv[1], {{**overrides, ("solver", "agent_devices"): k}})
    sol = jaxadmm.solve(cfg)
    out[str(k)] = dict(
        status=sol.status, outer=sol.outer_iterations, cost=sol.cost,
        inner_stops=sol.inner_stops, **{{f: getattr(sol, f).tolist() for f in {fields!r}}}
    )
json.dump(out, open(sys.argv[3], "w"))
"""


def _solve_on_four_devices(tmp_path, config, overrides):
    out = tmp_path / "sharded.json"
    env = dict(
        os.environ,
        XLA_FLAGS="--xla_force_host_platform_device_count=4",
        JAX_PLATFORMS="cpu",
        JAXADMM_NO_CACHE="1",
    )
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            SCRIPT.format(fields=FIELDS),
            str(config),
            json.dumps({".".join(k): v for k, v in overrides.items()}),
            str(out),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(out.read_text())


def test_agents_over_four_devices_equal_one_device(tmp_path):
    runs = _solve_on_four_devices(tmp_path, CONFIGS / "r19_3di_3d.toml", TEAM)
    one, four = runs["1"], runs["4"]
    for key in ("status", "outer", "inner_stops"):
        assert four[key] == one[key], key
    assert one["outer"] > 4  # past the held penalties: the multipliers and penalties moved
    np.testing.assert_allclose(four["cost"], one["cost"], rtol=1e-10)
    for f in FIELDS:
        np.testing.assert_allclose(
            np.array(four[f]), np.array(one[f]), rtol=0, atol=1e-9, err_msg=f
        )


def test_agent_devices_must_divide_the_team():
    with pytest.raises(ConfigError, match=r"solver\.agent_devices: must divide num_agents = 3"):
        jaxadmm.load_config(CONFIGS / "r19_3quad.toml", {("solver", "agent_devices"): 2})


def test_more_agent_devices_than_jax_sees_is_a_config_error():
    cfg = jaxadmm.load_config(
        CONFIGS / "r19_3di_3d.toml",
        {("problem", "num_agents"): 8, ("solver", "agent_devices"): 8},
    )
    with pytest.raises(ConfigError, match=r"solver\.agent_devices: JAX sees 1 device"):
        jaxadmm.solve(cfg)


def test_a_batch_refuses_agent_devices():
    cfg = jaxadmm.load_config(
        CONFIGS / "r19_3di_3d.toml",
        {("problem", "num_agents"): 4, ("solver", "agent_devices"): 2},
    )
    with pytest.raises(ConfigError, match=r"solver\.agent_devices: single solves only"):
        batch.solve_batch(cfg, 2, progress=False)
