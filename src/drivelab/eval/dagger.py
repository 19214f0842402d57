"""One DAgger episode: the student drives, the expert may take over, every plan step is labelled.

Ross et al. 2011 (Sec. 3, Algorithm 3.1) roll out the mixture ``π_i = β_i π* + (1 - β_i) π̂_i``
and label the states it visits with the expert. Here the mixture is drawn per plan segment
(``plan_every`` control steps, 0.5 s at the default 5): with probability β the expert's actions
drive the segment, else the student's (a checkpoint's agent through the PID, exactly as the
evaluator drives it). Per-step mixing would flip the controls at 10 Hz, which neither policy
ever does; a segment is the unit the student plans in. The expert runs alongside at every
control step, whoever drives, so its decision state follows the episode; at every plan step
its shadow rollout labels the frame (:mod:`drivelab.sim.relabel`).

The shard is an ordinary expert shard plus :data:`drivelab.schema.LABEL_FIELDS`: ``action`` is
the expert's action at each step (the imitation label), ``perturbed`` all False (no collection
noise: the student's own errors are the off-distribution states), ``expert_driven`` what
drove. Its metadata carries the round's bookkeeping: β, expert-driven steps, labelled frames
and the CPU seconds spent labelling and stepping the real simulator.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from drivelab.errors import DrivelabError
from drivelab.eval.agent import ModelAgent
from drivelab.eval.rollout import build_agent
from drivelab.schema import OUTCOME_KEYS
from drivelab.sim.expert import make_expert
from drivelab.sim.randomize import randomized_config
from drivelab.sim.record import StepRecorder, sensor_recorder
from drivelab.sim.relabel import Labeller
from drivelab.sim.suite import SCENARIOS, make_env


def segment_draws(seed: int, round_index: int, segments: int, beta: float) -> np.ndarray:
    """``[segments]`` True where the expert drives that plan segment: Bernoulli(β) draws from
    a generator of (seed, round), so a redone episode draws the same mixture."""
    rng = np.random.default_rng([int(seed), int(round_index), 0xDA66E7])
    return rng.random(int(segments)) < float(beta)


def _student_observer(agent: Any, recorder: dict[str, Any], image_size: Any) -> Any:
    """``(env, shard_record) -> record`` for the student: the shard's own record where the
    student sees the recorded top-down image at the recorded size (one render per step),
    else its own camera (as the evaluator renders it)."""
    spec = getattr(agent, "spec", None)
    extra = sensor_recorder(spec)
    size = tuple(getattr(spec, "image_size", ()) or ())
    wanted = tuple(image_size) if not isinstance(image_size, int) else (image_size, image_size)
    if not extra and (not size or size == wanted):
        return lambda env, record: record
    own = StepRecorder(**{**recorder, "image_size": list(size) or image_size}, bev=False, **extra)
    no_action = np.zeros(2, np.float32)
    return lambda env, record: own.record(env, no_action)


def run_dagger_episode(
    scenario: str, seed: int, settings: dict[str, Any]
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Drive one β-mixed episode and label its plan steps (runs in a worker).

    ``settings``: ``ckpt`` (the student), ``controller``, ``plan_every``, ``beta``,
    ``round``, ``horizon``, ``recorder`` (collect.recorder), ``max_steps`` and ``randomize``
    (resolved ``dagger.randomize`` ranges, :func:`drivelab.sim.randomize.resolve_randomize`;
    None: the scenarios' default traffic)."""
    started = time.perf_counter()
    plan_every = int(settings["plan_every"])
    beta = float(settings["beta"])
    # randomised traffic (dagger.randomize): the episode's own env config, as collection's
    config = randomized_config(scenario, settings.get("randomize"), int(seed))
    env = make_env(scenario, config=config)
    try:
        env.reset(seed=int(seed))
        expert = make_expert(env)
        expert.reset(env)
        student = build_agent(
            "checkpoint",
            {
                "controller": settings["controller"],
                "ckpt": settings["ckpt"],
                "plan_every": plan_every,
            },
        )
        if not isinstance(student, ModelAgent):
            raise DrivelabError(
                f"DAgger's student {settings['ckpt']} is an RL policy, not an imitation model: "
                f"the expert's labels are waypoints, which only drivelab.train models learn."
            )
        student.reset(env)
        recorder = StepRecorder(**settings["recorder"])
        observe = _student_observer(
            student, settings["recorder"], settings["recorder"].get("image_size", 64)
        )
        label = Labeller(int(settings["horizon"]))
        max_steps = int(settings.get("max_steps") or 10_000)
        draws = segment_draws(seed, settings["round"], max_steps // plan_every + 1, beta)
        steps: list[dict[str, np.ndarray]] = []
        sim_cpu = 0.0
        info: dict[str, Any] = {}
        t = 0
        while True:
            # the label first: the shadow copies the expert as it is before acting at t, the
            # state the expert that drove would act from (its act may advance timers)
            labelled = t % plan_every == 0
            if labelled:
                waypoints, mask = label(env, expert, StepRecorder.pose(env))
            else:
                waypoints = np.zeros((label.horizon, 2), np.float32)
                mask = np.zeros(label.horizon, bool)
            expert_action = np.asarray(expert.act(env), np.float32).reshape(2)
            record = recorder.record(env, expert_action, False)
            student_action = np.asarray(student.act(env, observe(env, record)), np.float32)
            by_expert = bool(draws[min(t // plan_every, len(draws) - 1)])
            record.update(
                label_waypoints=waypoints,
                label_mask=mask,
                labelled=np.bool_(labelled),
                expert_driven=np.bool_(by_expert),
            )
            steps.append(record)
            executed = expert_action if by_expert else student_action.reshape(2)
            tick = time.process_time()
            _, _, terminated, truncated, info = env.step(executed)
            sim_cpu += time.process_time() - tick
            t += 1
            if terminated or truncated or t >= max_steps:
                break
        status = info.get("drivelab", {})
    finally:
        env.close()
    arrays = {key: np.stack([s[key] for s in steps]) for key in steps[0]}
    meta = {
        "episode_id": f"{scenario}-{int(seed):05d}",
        "scenario": scenario,
        "ability": SCENARIOS[scenario].ability,
        "seed": int(seed),
        "length": len(steps),
        "perturbed_steps": 0,
        "outcome": {k: status.get(k) for k in OUTCOME_KEYS},
        "round": int(settings["round"]),
        "beta": beta,
        "expert_steps": int(arrays["expert_driven"].sum()),
        "labelled_frames": label.frames,
        "label_cpu_s": round(label.cpu_s, 4),
        "sim_cpu_s": round(sim_cpu, 4),
        "wall_time_s": round(time.perf_counter() - started, 3),
    }
    if config:
        meta["randomized"] = config
    return arrays, meta
