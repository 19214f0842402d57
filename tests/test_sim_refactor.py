"""The scenario suite drives exactly as recorded: a regression guard for the simulation layer.

For every scenario of the suite and two seeds, the expert and a zero action (constant
speed, no steering: it crashes, leaves the road, runs the red light, speeds) each drive an
episode for the steps of :data:`LENGTHS`. :func:`record` keeps, each step, the ego's pose
and speed, the action, reward, termination, truncation, the observation,
``info["drivelab"]`` (outcome flags, infraction counts) and the route bookkeeping
(``route_lanes``, ``route_length``, ``route_progress``, ``command``, ``goal_position``,
``route_index`` where a scenario has one). ``tests/data/sim_reference.json.gz`` holds
every episode driven to its end: per step a digest of the discrete data (flags, counts,
route, command, the layout of the data) and every float. The tests compare the discrete
data exactly and the floats within :data:`ATOL` + :data:`RTOL` x |recorded| ("fast": the
first steps of each episode; "full": whole episodes). A tolerance, not digests of rounded
floats: the same code on another machine differs in the last bits, and a digest of floats
rounded to 9 significant digits breaks on a value next to a rounding boundary or on one that
is zero up to rounding (intersection/0/expert, recorded 2026-12-15: an NPC's heading one ulp
off pi for one step, its vy 3.7e-15 here against 8.0e-16 there, failed the old digests).
A change to a scenario, an expert or highway-env that alters what happens fails them; after
an intended change, record anew with ``python tests/test_sim_refactor.py --write`` and say
why in the commit. ``--dump PATH STEPS`` writes a whole recording, for a field-by-field
comparison.
"""

from __future__ import annotations

import copy
import gzip
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

REFERENCE = Path(__file__).parent / "data" / "sim_reference.json.gz"
SEEDS = (0, 1)
#: (expert steps, zero-action steps) per episode: "fast" runs in seconds (lane changes,
#: braking, the first crashes), "full" drives every episode to its end (goals, timeouts, red
#: lights, speeding; slow)
LENGTHS = {"fast": (10, 40), "full": (600, 600)}


def _plain(value: Any) -> Any:
    """JSON-able copy (tuples -> lists, numpy -> Python)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _bookkeeping(u: Any) -> dict[str, Any]:
    out = {
        "route_lanes": u.route_lanes(),
        "route_length": u.route_length(),
        "route_progress": u.route_progress(),
        "command": u.command(),
        "goal_position": u.goal_position(),
    }
    if callable(getattr(u, "route_index", None)):
        out["route_index"] = u.route_index()
    return _plain(out)


def record(name: str, seed: int, policy: str, steps: int) -> dict[str, Any]:
    """One episode of scenario ``name`` (at most ``steps`` steps) driven by ``policy``
    (``"expert"`` or ``"zero"``), as plain data."""
    from drivelab.sim.expert import make_expert
    from drivelab.sim.suite import make_env

    env = make_env(name, render=False)
    try:
        obs, _ = env.reset(seed=seed)
        u = env.unwrapped
        expert = make_expert(env) if policy == "expert" else None
        if expert is not None:
            expert.reset(env)
        out: dict[str, Any] = {"start": _bookkeeping(u), "obs0": _plain(obs), "steps": []}
        for _ in range(steps):
            action = expert.act(env) if expert is not None else np.zeros(2, np.float32)
            obs, reward, terminated, truncated, info = env.step(action)
            ego = u.vehicle
            out["steps"].append(
                _plain(
                    {
                        "ego": [*ego.position, ego.heading, ego.speed],
                        "action": action,
                        "reward": reward,
                        "terminated": terminated,
                        "truncated": truncated,
                        "drivelab": info["drivelab"],
                        "bookkeeping": _bookkeeping(u),
                        "obs": obs,
                    }
                )
            )
            if terminated or truncated:
                break
        return out
    finally:
        env.close()


def record_suite(expert_steps: int, zero_steps: int) -> dict[str, dict[str, Any]]:
    """``{"<scenario>/<seed>/<policy>": record(...)}`` over the suite."""
    from drivelab.sim.suite import suite_names

    return {
        f"{name}/{seed}/{policy}": record(name, seed, policy, steps)
        for name in suite_names()
        for seed in SEEDS
        for policy, steps in (("expert", expert_steps), ("zero", zero_steps))
    }


#: Float tolerance of the comparison: ``|now - recorded| <= ATOL + RTOL * |recorded|``.
#: Machine-level float noise is far below it: the same code on another CPU, libm or numpy
#: build differs by ~1e-14 relative in float64 (this machine with numpy's AVX-512 loops on
#: and off: 1.4e-14 m on the ego pose after 99 steps) and by a float32 ulp (1.2e-7
#: relative) in the observation, and a value that is zero up to rounding (an NPC's vy at
#: heading pi, ``speed * sin(pi)`` ~ 1e-16) differs in all its digits. Real changes (a gain,
#: a spawn position, an IDM constant) move the states by millimetres or more.
ATOL = 1e-6
RTOL = 1e-6


def _leaves(value: Any, path: str = "") -> list[tuple[str, Any]]:
    """``(path, leaf)`` pairs in a canonical order (dict keys sorted)."""
    if isinstance(value, dict):
        return [kv for k in sorted(value) for kv in _leaves(value[k], f"{path}/{k}")]
    if isinstance(value, list):
        return [kv for i, v in enumerate(value) for kv in _leaves(v, f"{path}[{i}]")]
    return [(path, value)]


def _split(value: Any) -> tuple[list[Any], list[str], list[float]]:
    """``value`` as its discrete part (every non-float leaf with its path, and the paths of
    the float leaves: the layout), the float leaves' paths and the float leaves."""
    discrete: list[Any] = []
    paths: list[str] = []
    floats: list[float] = []
    for path, leaf in _leaves(value):
        if isinstance(leaf, float):
            discrete.append(path)
            paths.append(path)
            floats.append(leaf)
        else:
            discrete.append([path, leaf])
    return discrete, paths, floats


def _stored(x: float) -> float:
    """A float as the reference keeps it: 10 significant digits (1e-10 relative, far inside
    RTOL), magnitudes below ATOL / 1000 as 0.0 (rounding noise around zero)."""
    return 0.0 if abs(x) < ATOL / 1000 else float(f"{x:.10g}")


def _digest(discrete: Any) -> str:
    """Digest of discrete data only: nothing in it hangs on a float's last bit."""
    return hashlib.sha256(json.dumps(discrete, sort_keys=True).encode()).hexdigest()[:16]


def summarise(episode: dict[str, Any]) -> dict[str, Any]:
    """What the reference keeps of an episode: its length, its last step (for the message),
    and for its start and each step the floats (:func:`_stored`) and a digest of the
    discrete rest (:func:`_split`)."""
    steps = episode["steps"]
    start, _, start_floats = _split([episode["start"], episode["obs0"]])
    parts = [_split(step) for step in steps]
    return {
        "length": len(steps),
        "last": {k: v for k, v in steps[-1].items() if k != "obs"},
        "start": _digest(start),
        "start_floats": [_stored(x) for x in start_floats],
        "discrete": [_digest(d) for d, _, _ in parts],
        "floats": [[_stored(x) for x in f] for _, _, f in parts],
    }


def _float_problem(paths: list[str], now: list[float], recorded: list[float]) -> str:
    """The first float of ``now`` off ``recorded`` by more than the tolerance, in words."""
    a, b = np.asarray(now, dtype=float), np.asarray(recorded, dtype=float)
    bad = np.flatnonzero(~(np.abs(a - b) <= ATOL + RTOL * np.abs(b)))
    if not len(bad):
        return ""
    j = int(bad[0])
    x, y = float(a[j]), float(b[j])
    return (
        f"{paths[j]} is {x!r} now, recorded {y!r} (|difference| {abs(x - y):.3g}, "
        f"tolerance {ATOL + RTOL * abs(y):.3g}; {len(bad)} of {len(a)} floats off)"
    )


def compare(
    expected: dict[str, Any], episode: dict[str, Any], steps: int | None = None
) -> list[str]:
    """Differences, in words, between the reference summary ``expected`` and an ``episode``
    (:func:`record`) of the same scenario, seed and policy: the discrete data (flags,
    counts, route, command, the episode's length, the layout of the data) exactly, the
    floats within ``ATOL + RTOL * |recorded|``. ``steps``: ``episode`` was recorded for at
    most that many steps, to match the recorded episode's first steps (the "fast" check)."""
    start, paths, floats = _split([episode["start"], episode["obs0"]])
    if _digest(start) != expected["start"]:
        return ["the scene at reset differs (route, goal or the layout of the observation)"]
    problem = _float_problem(paths, floats, expected["start_floats"])
    if problem:
        return [f"the scene at reset differs: {problem}"]
    for t, step in enumerate(episode["steps"][: expected["length"]]):
        discrete, paths, floats = _split(step)
        if _digest(discrete) != expected["discrete"][t]:
            now = {k: v for k, v in step.items() if k != "obs"}
            return [
                f"step {t} differs in a discrete outcome (flags, counts, route, command or "
                f"the layout of the data): now {now}; the recorded episode ends "
                f"{expected['last']}"
            ]
        problem = _float_problem(paths, floats, expected["floats"][t])
        if problem:
            return [f"step {t}: {problem}"]
    length = len(episode["steps"])
    if length != (expected["length"] if steps is None else min(expected["length"], steps)):
        return [f"ends after {length} steps, recorded {expected['length']}"]
    return []


def _reference() -> dict[str, Any]:
    return json.loads(gzip.decompress(REFERENCE.read_bytes()))


def _check(length: str) -> None:
    reference = _reference()
    expert_steps, zero_steps = LENGTHS[length]
    episodes = record_suite(expert_steps, zero_steps)
    assert sorted(episodes) == sorted(reference), "the suite's scenarios changed"
    problems = [
        f"{key}: {p}"
        for key, summary in reference.items()
        for p in compare(
            summary, episodes[key], expert_steps if key.endswith("/expert") else zero_steps
        )
    ]
    assert not problems, "the simulation no longer drives as recorded:\n" + "\n".join(problems)


def test_suite_drives_as_recorded() -> None:
    """The first steps of every episode (the reference holds whole episodes)."""
    _check("fast")


@pytest.mark.slow
def test_suite_drives_whole_episodes_as_recorded() -> None:
    _check("full")


def _episode() -> dict[str, Any]:
    return {
        "start": {"route_length": 100.0},
        "obs0": [[1.0, 0.0]],
        "steps": [
            {
                "ego": [float(t), 0.0],
                "obs": [[1.0, 8.1e-16]],
                "drivelab": {"success": False, "off_road_steps": 0},
            }
            for t in range(25)
        ],
    }


def _changed(edit: Any) -> dict[str, Any]:
    episode = copy.deepcopy(_episode())
    edit(episode)
    return episode


def test_compare_finds_a_changed_step() -> None:
    """The comparison itself: a real change in a step, in the scene or in the length is
    found; machine-level float noise is not."""
    base = summarise(_episode())
    assert compare(base, _episode()) == []
    assert compare(json.loads(json.dumps(base)), _episode()) == []  # as stored
    # float noise: ~1e-14 relative, a float32 ulp, digits of a value that is zero up to
    # rounding (intersection/0/expert step 90: an NPC's vy 3.7e-15 here, 8.0e-16 recorded),
    # a value on a rounding boundary of 9 significant digits (what the old digests hung on)
    for x in (12.0 * (1 + 1e-14), float(np.nextafter(np.float32(12.0), np.float32(13.0)))):
        assert compare(base, _changed(lambda e, x=x: e["steps"][12]["ego"].__setitem__(0, x))) == []
    assert compare(base, _changed(lambda e: e["steps"][12]["obs"][0].__setitem__(1, 3.7e-15))) == []
    edge = _changed(lambda e: e["steps"][3]["ego"].__setitem__(1, 1.0000000005))
    assert (
        compare(
            summarise(edge),
            _changed(lambda e: e["steps"][3]["ego"].__setitem__(1, 1.0000000004999)),
        )
        == []
    )
    # real changes: a millimetre, 0.1 mm on a value of 20 m, a flag, a count, the length
    problem = compare(base, _changed(lambda e: e["steps"][12]["ego"].__setitem__(1, 1e-3)))
    assert problem and "step 12: /ego[1] is 0.001 now, recorded 0.0" in problem[0]
    assert compare(base, _changed(lambda e: e["steps"][20]["ego"].__setitem__(0, 20.0 + 1e-4)))
    flag = compare(base, _changed(lambda e: e["steps"][7]["drivelab"].__setitem__("success", True)))
    assert flag and "step 7 differs in a discrete outcome" in flag[0]
    count = _changed(lambda e: e["steps"][9]["drivelab"].__setitem__("off_road_steps", 1))
    assert "step 9 differs" in compare(base, count)[0]
    scene = _changed(lambda e: e["start"].__setitem__("route_length", 100.5))
    assert "at reset" in compare(base, scene)[0]
    short = _changed(lambda e: e["steps"].__delitem__(slice(20, None)))
    assert "ends after 20 steps" in compare(base, short)[0]
    assert compare(base, short, steps=20) == []  # the fast check: a prefix
    assert "ends after 20 steps" in compare(base, short, steps=21)[0]


def _write(path: Path, episodes: dict[str, dict[str, Any]]) -> None:
    text = json.dumps({key: summarise(ep) for key, ep in episodes.items()}, sort_keys=True)
    path.write_bytes(gzip.compress(text.encode(), mtime=0))


if __name__ == "__main__":
    # --write: record the reference; --dump PATH STEPS: a full recording, both policies
    if sys.argv[1:2] == ["--write"]:
        REFERENCE.parent.mkdir(exist_ok=True)
        _write(REFERENCE, record_suite(*LENGTHS["full"]))
    elif sys.argv[1:2] == ["--dump"] and len(sys.argv) == 4:
        steps = int(sys.argv[3])
        Path(sys.argv[2]).write_text(json.dumps(record_suite(steps, steps)))
    else:
        sys.exit("usage: python tests/test_sim_refactor.py --write | --dump PATH STEPS")
