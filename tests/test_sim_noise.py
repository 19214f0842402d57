"""Collection noise (drivelab.sim.noise): deterministic, bounded, flagged, expert labels kept."""

from __future__ import annotations

import numpy as np
import pytest

from drivelab.sim.noise import ActionNoise


def run(noise: ActionNoise, steps: int = 400) -> tuple[np.ndarray, np.ndarray]:
    expert = np.array([0.1, -0.05], np.float32)
    out, flags = zip(*(noise(expert) for _ in range(steps)), strict=True)
    return np.stack(out), np.array(flags)


def test_noise_is_deterministic_per_episode_and_flags_every_changed_step():
    a = ActionNoise(episode_fraction=1.0, start_prob=0.05)
    a.reset("overtake", 3)
    b = ActionNoise(episode_fraction=1.0, start_prob=0.05)
    b.reset("overtake", 3)
    (xa, fa), (xb, fb) = run(a), run(b)
    assert np.array_equal(xa, xb) and np.array_equal(fa, fb)
    c = ActionNoise(episode_fraction=1.0, start_prob=0.05)
    c.reset("overtake", 4)
    assert not np.array_equal(run(c)[0], xa)
    expert = np.array([0.1, -0.05], np.float32)
    changed = np.any(np.abs(xa - expert) > 1e-7, axis=1)
    assert np.array_equal(changed, fa) or (changed <= fa).all()  # unflagged steps untouched
    assert 0.05 < fa.mean() < 0.6


def test_perturbations_are_triangular_bounded_and_of_the_configured_length():
    noise = ActionNoise(
        episode_fraction=1.0, start_prob=1.0, min_steps=5, max_steps=5, steer=0.3, accel=0.2
    )
    noise.reset("cut_in", 0)
    x, flags = run(noise, 5)
    offset = x - np.array([0.1, -0.05], np.float32)
    assert flags.all()
    assert np.abs(offset[:, 1]).max() <= 0.3 + 1e-6 and np.abs(offset[:, 0]).max() <= 0.2 + 1e-6
    mag = np.abs(offset[:, 1])
    assert mag[2] == pytest.approx(mag.max()) and mag[0] < mag[1] < mag[2] > mag[3] > mag[4]


def test_episode_fraction_and_off_switch():
    active = []
    for seed in range(400):
        n = ActionNoise(episode_fraction=0.5)
        n.reset("overtake", seed)
        active.append(n.active)
    assert 0.4 < np.mean(active) < 0.6
    off = ActionNoise(episode_fraction=0.0, start_prob=1.0)
    off.reset("overtake", 1)
    x, flags = run(off, 50)
    assert not flags.any() and np.allclose(x, [0.1, -0.05])
    with pytest.raises(ValueError, match="min_steps"):
        ActionNoise(min_steps=5, max_steps=2)


def test_collected_episode_stores_expert_actions_and_flags_noise():
    """A real episode with noise: perturbed steps are flagged, the expert still succeeds."""
    from drivelab.commands.collect import run_episode

    noise = {
        "episode_fraction": 1.0,
        "start_prob": 0.05,
        "min_steps": 4,
        "max_steps": 10,
        "steer": 0.4,
        "accel": 0.4,
    }
    arrays, meta = run_episode(
        "cut_in", 3, {"recorder": {"image_size": 32, "bev": False}, "noise": noise}
    )
    flags = arrays["perturbed"]
    assert flags.dtype == bool and 0 < flags.sum() < len(flags)
    assert meta["perturbed_steps"] == int(flags.sum()) and meta["outcome"]["success"]
    clean, _ = run_episode("cut_in", 3, {"recorder": {"image_size": 32, "bev": False}})
    assert not clean["perturbed"].any()
    # noise moves the ego off the clean trajectory: the recovery the windows then teach
    n = min(len(clean["pose"]), len(arrays["pose"]))
    assert np.abs(clean["pose"][:n, 1] - arrays["pose"][:n, 1]).max() > 0.2
