"""The RL state and the BEV equal what the code before the fast state path gave.

``tests/data/state_golden.npz`` holds, for a few control steps of several scenarios (straight,
curved and merging roads, signals, obstacles) from fixed seeds and actions, every field of the
Think2Drive state (:class:`drivelab.rl.observation.StateBuilder` with ``rl.state.bev``, at
``action_repeat`` 2) and the live BEV at the dataset's 64 x 64 / 1 m and the finer
128 x 128 / 0.5 m, as written by commit 13139fc (``python tests/test_state_golden.py``
rewrites it: only do that on a commit whose state is the reference). The BEV must be
bit-identical; the float fields equal within 1e-6.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

GOLDEN = Path(__file__).parent / "data" / "state_golden.npz"
SCENES = (
    ("overtake", 0),
    ("roundabout", 1),
    ("intersection", 2),
    ("traffic_light", 3),
    ("ramp_merge", 4),
    ("stf_obstacles_abcd", 5),
)
STEPS = 9  # control steps per scene; the state is observed every 2 (action_repeat)


def scene_states() -> dict[str, np.ndarray]:
    """``{"<scene>/<step>/<field>": array}`` of :data:`SCENES` (see the module docstring)."""
    from drivelab.rl.observation import StateBuilder
    from drivelab.sim.bev import BEVRasterizer
    from drivelab.sim.suite import make_env
    from drivelab_dreamer.state import BEVHistory

    fine = BEVRasterizer(size=128, resolution=0.5)
    coarse = BEVRasterizer()
    out: dict[str, np.ndarray] = {}
    for name, seed in SCENES:
        env = make_env(name, render=False)
        env.reset(seed=seed)
        piece = BEVHistory({"size": 32, "resolution": 2.0, "history": 4, "previous": 4}, every=2)
        state = StateBuilder(neighbours=8, pieces={"bev": piece}, every=2)
        state.reset(env)
        rng = np.random.default_rng(seed)
        action = np.zeros(2, np.float32)
        for t in range(STEPS):
            if t > 0:
                state.tick(env)
            if t % 2 == 0:
                for field, value in state.observe(env).items():
                    out[f"{name}/{t}/{field}"] = value
                out[f"{name}/{t}/bev64"] = coarse(env)
                out[f"{name}/{t}/bev128"] = fine(env)
                action = rng.uniform(-0.6, 0.6, 2).astype(np.float32)
                state.record_action(action)
            _, _, term, trunc, _ = env.step(action)
            if term or trunc:
                break
        env.close()
    return out


@pytest.mark.skipif(not GOLDEN.exists(), reason="no golden state file")
def test_state_and_bev_equal_the_golden():
    pytest.importorskip("drivelab_dreamer")
    golden = dict(np.load(GOLDEN))
    now = scene_states()
    assert sorted(now) == sorted(golden)
    for key, want in golden.items():
        got = now[key]
        assert got.dtype == want.dtype and got.shape == want.shape, key
        if want.dtype == np.uint8:
            np.testing.assert_array_equal(got, want, err_msg=key)
        else:
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-6, err_msg=key)
    # the scenes exercise every BEV channel somewhere
    for ch in range(6):
        assert any(now[k][ch].any() for k in now if k.endswith("bev64")), ch


def test_batched_state_and_bev_equal_the_per_env_ones():
    """``StateBuilder.observe_batch`` / ``BEVRasterizer.render_batch`` over the envs of
    :data:`SCENES` in lockstep (different roads, lane widths, signals, obstacles, episodes
    started at different steps, one scene twice) equal each env's own state and BEV."""
    pytest.importorskip("drivelab_dreamer")
    from drivelab.rl.observation import StateBuilder
    from drivelab.sim.bev import BEVRasterizer
    from drivelab.sim.suite import make_env
    from drivelab_dreamer.state import BEVHistory

    scenes = (*SCENES, SCENES[0])
    envs, builders, rngs = [], [], []
    for name, seed in scenes:
        env = make_env(name, render=False)
        env.reset(seed=seed)
        piece = BEVHistory({"size": 32, "resolution": 2.0, "history": 4, "previous": 4}, every=2)
        builders.append(StateBuilder(neighbours=8, pieces={"bev": piece}, every=2))
        builders[-1].reset(env)
        envs.append(env)
        rngs.append(np.random.default_rng(seed))
    rasters = (BEVRasterizer(), BEVRasterizer(size=128, resolution=0.5))
    actions = [np.zeros(2, np.float32) for _ in envs]
    checked = 0
    for t in range(STEPS):
        live = [j for j in range(len(envs)) if t >= j % 3]  # staggered starts
        if t > 0:
            for j in live:
                if t - 1 >= j % 3:
                    builders[j].tick(envs[j])
        if t % 2 == 0:
            for order in (live, live[::-1]):
                batch = StateBuilder.observe_batch(
                    [builders[j] for j in order], [envs[j] for j in order]
                )
                for j, got in zip(order, batch, strict=True):
                    want = builders[j].observe(envs[j])
                    assert sorted(got) == sorted(want)
                    for key in want:
                        assert got[key].dtype == want[key].dtype, key
                        np.testing.assert_array_equal(got[key], want[key], err_msg=f"{j}/{key}")
                for raster in rasters:
                    for dynamic in (True, False):
                        stack = raster.render_batch([envs[j] for j in order], dynamic)
                        for j, got in zip(order, stack, strict=True):
                            np.testing.assert_array_equal(got, raster.render(envs[j], dynamic))
                checked += len(order)
            for j in live:
                actions[j] = rngs[j].uniform(-0.6, 0.6, 2).astype(np.float32)
                builders[j].record_action(actions[j])
        for j in live:
            envs[j].step(actions[j])
    assert checked >= 4 * len(envs)
    for env in envs:
        env.close()


if __name__ == "__main__":  # rewrite the golden file from this checkout's state code
    np.savez_compressed(GOLDEN, **scene_states())
    print(f"wrote {GOLDEN}", file=sys.stderr)
