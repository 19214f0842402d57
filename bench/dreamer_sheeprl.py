"""``python -m bench.dreamer_sheeprl [--image 64 --channels C --vector K --actions A --steps N
--size XS ...]``: sheeprl's DreamerV3 gradient steps per second, the peer of drivelab's Dreamer.

Needs the bench extra (``pip install -e ".[bench]"``: sheeprl). Everything is sheeprl's own
code: the config is sheeprl's Hydra composition of ``exp=dreamer_v3 algo=dreamer_v3_<size>``
(its ``config.yaml``, as its CLI composes it); the models come from
``sheeprl.algos.dreamer_v3.agent.build_agent`` on a CPU Lightning Fabric instantiated from the
composed ``fabric`` node; a gradient step is what sheeprl's training loop runs per step: the
slow critic's EMA toward the critic (``main``'s inline update, every step with ``tau``), then
``sheeprl.algos.dreamer_v3.dreamer_v3.train`` (world model, then actor and critic on the
trajectories imagined from every posterior state of the batch). The replay batches are
synthetic (``[T, B, ...]`` float tensors, as ``sample_batches`` yields them) and made before
the clock starts, so the time is the learner's alone, not replay sampling or the simulator.

Observation keys with shape ``[C, H, W]`` go to the CNN encoder and decoder (a BEV: binary
masks scaled to 0/255, as sheeprl expects images), keys with shape ``[K]`` to the MLP ones;
actions are one-hots of ``action_dim`` discrete actions. The run mirrors sheeprl's default
logging level (``metric.log_level=1``: the posterior/prior entropies are computed and the
metric aggregator updated each step), with no logger, checkpoint or environment.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import statistics
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from drivelab.errors import CompositionError, DrivelabError

SIZES = ("XS", "S", "M", "L", "XL")
#: the keys ``train`` reads from a batch besides the observations (``sample_batches``' output)
BATCH_KEYS = ("actions", "rewards", "terminated", "truncated", "is_first")


def _require_sheeprl() -> str:
    try:
        import sheeprl
    except ImportError:
        raise DrivelabError(
            "bench.dreamer_sheeprl needs sheeprl, an optional bench dependency: "
            'pip install -e ".[bench]" (it is never needed to use drivelab itself).'
        ) from None
    return sheeprl.__version__


def split_keys(obs_shapes: Mapping[str, Sequence[int]]) -> tuple[list[str], list[str]]:
    """CNN keys ([C, H, W], square power-of-two images of one size) and MLP keys ([K])."""
    cnn = [k for k, s in obs_shapes.items() if len(s) == 3]
    mlp = [k for k, s in obs_shapes.items() if len(s) == 1]
    bad = [k for k, s in obs_shapes.items() if len(s) not in (1, 3) or min(s) < 1]
    if bad or not obs_shapes:
        raise CompositionError(
            f"obs_shapes {dict(obs_shapes)}: every key needs a shape [C, H, W] (an image for "
            "the CNN encoder) or [K] (a vector for the MLP encoder), with positive sizes."
        )
    sizes = {tuple(obs_shapes[k][1:]) for k in cnn}
    if len(sizes) > 1:
        raise CompositionError(
            f"the image keys {cnn} have different sizes {sorted(sizes)}: sheeprl's CNN encoder "
            "stacks them on the channels, so give them one [H, W]."
        )
    if sizes:
        h, w = sizes.pop()
        if h != w or h < 8 or 2 ** int(math.log2(h)) != h:
            raise CompositionError(
                f"image size {h}x{w}: sheeprl's DreamerV3 needs square power-of-two images of "
                "at least 8x8 (its CNN halves them down to 4x4), e.g. --image 64."
            )
    return cnn, mlp


def compose_config(
    obs_shapes: Mapping[str, Sequence[int]],
    size: str = "XS",
    batch_size: int = 16,
    seq_len: int = 64,
    overrides: Sequence[str] = (),
) -> Any:
    """sheeprl's composed and resolved config (its ``dotdict``, as its CLI hands to ``main``)
    for ``exp=dreamer_v3 algo=dreamer_v3_<size>``, on one CPU device, with the keys of
    ``obs_shapes`` as the encoder and decoder keys. ``overrides`` are sheeprl Hydra overrides
    applied last (e.g. ``algo.horizon=5``)."""
    _require_sheeprl()
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf
    from sheeprl.utils.utils import dotdict

    if size not in SIZES:
        raise CompositionError(f"size {size!r}: sheeprl's DreamerV3 sizes are {', '.join(SIZES)}.")
    if batch_size < 1 or seq_len < 2:
        raise CompositionError(
            f"batch_size={batch_size}, seq_len={seq_len}: need a batch of at least 1 sequence "
            "of at least 2 steps."
        )
    cnn, mlp = split_keys(obs_shapes)
    screen = int(obs_shapes[cnn[0]][-1]) if cnn else 64
    fixed = [
        "exp=dreamer_v3",
        f"algo=dreamer_v3_{size}",
        # no environment is made: `dummy` only fills env.* (screen_size sets the CNN's stages)
        "env=dummy",
        f"env.screen_size={screen}",
        "fabric.accelerator=cpu",
        "fabric.devices=1",
        "fabric.strategy=auto",
        f"algo.per_rank_batch_size={batch_size}",
        f"algo.per_rank_sequence_length={seq_len}",
        f"algo.cnn_keys.encoder=[{','.join(cnn)}]",
        f"algo.cnn_keys.decoder=[{','.join(cnn)}]",
        f"algo.mlp_keys.encoder=[{','.join(mlp)}]",
        f"algo.mlp_keys.decoder=[{','.join(mlp)}]",
        "model_manager.disabled=true",
    ]
    # a caller inside a Hydra app (drivelab's own entry points) keeps its global Hydra
    gh = GlobalHydra.instance()
    saved = gh.hydra if gh.is_initialized() else None
    gh.clear()
    try:
        with initialize_config_module(config_module="sheeprl.configs", version_base="1.3"):
            cfg = compose("config", overrides=[*fixed, *overrides])
    finally:
        if saved is not None:
            GlobalHydra.instance().initialize(saved)
    return dotdict(OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True))


def sizes_of(cfg: Any) -> dict[str, Any]:
    """The sizes and the training recipe of the composed config, for building a peer at the
    same sizes."""
    a, wm = cfg.algo, cfg.algo.world_model
    return {
        "recurrent_state_size": wm.recurrent_model.recurrent_state_size,
        "recurrent_dense_units": wm.recurrent_model.dense_units,
        "stochastic_size": wm.stochastic_size,
        "discrete_size": wm.discrete_size,
        "transition_hidden_size": wm.transition_model.hidden_size,
        "representation_hidden_size": wm.representation_model.hidden_size,
        "dense_units": a.dense_units,
        "mlp_layers": a.mlp_layers,
        "cnn_channels_multiplier": wm.encoder.cnn_channels_multiplier,
        "cnn_stages": int(math.log2(cfg.env.screen_size)) - 2,
        "reward_bins": wm.reward_model.bins,
        "critic_bins": a.critic.bins,
        "horizon": a.horizon,
        "batch_size": a.per_rank_batch_size,
        "seq_len": a.per_rank_sequence_length,
    }


def recipe_of(cfg: Any) -> dict[str, Any]:
    """What a fair peer's gradient step must match besides the sizes."""
    a, wm = cfg.algo, cfg.algo.world_model
    return {
        "gamma": a.gamma,
        "lmbda": a.lmbda,
        "unimix": a.unimix,
        "kl_dynamic": wm.kl_dynamic,
        "kl_representation": wm.kl_representation,
        "kl_free_nats": wm.kl_free_nats,
        "continue_scale_factor": wm.continue_scale_factor,
        "decoupled_rssm": wm.decoupled_rssm,
        "learnable_initial_recurrent_state": wm.learnable_initial_recurrent_state,
        "world_model_lr": wm.optimizer.lr,
        "world_model_eps": wm.optimizer.eps,
        "world_model_clip_gradients": wm.clip_gradients,
        "actor_lr": a.actor.optimizer.lr,
        "critic_lr": a.critic.optimizer.lr,
        "actor_critic_eps": a.actor.optimizer.eps,
        "actor_clip_gradients": a.actor.clip_gradients,
        "critic_clip_gradients": a.critic.clip_gradients,
        "fused_adam": bool(wm.optimizer.get("fused", False)),
        "ent_coef": a.actor.ent_coef,
        "objective_mix": a.actor.objective_mix,
        "moments": dict(a.actor.moments),
        "slow_critic_tau": a.critic.tau,
        "slow_critic_every": a.critic.per_rank_target_network_update_freq,
        "layer_norm_eps": a.mlp_layer_norm.kw.eps,
        "activation": a.dense_act,
        "hafner_initialization": a.hafner_initialization,
        "compile": bool(a.compile.enabled),
        "precision": cfg.fabric.precision,
    }


def synthetic_batch(
    obs_shapes: Mapping[str, Sequence[int]],
    cnn_keys: Sequence[str],
    action_dim: int,
    batch_size: int,
    seq_len: int,
    generator: torch.Generator,
) -> dict[str, torch.Tensor]:
    """One replay batch as ``sample_batches`` yields it: ``[T, B, ...]`` float32 tensors;
    images are binary masks in sheeprl's 0..255 range, a few episodes end inside the window."""
    t, b = seq_len, batch_size
    out: dict[str, torch.Tensor] = {}
    for k, shape in obs_shapes.items():
        if k in cnn_keys:
            out[k] = (torch.rand(t, b, *shape, generator=generator) < 0.2).float() * 255.0
        else:
            out[k] = torch.randn(t, b, *shape, generator=generator)
    idx = torch.randint(action_dim, (t, b), generator=generator)
    out["actions"] = torch.nn.functional.one_hot(idx, action_dim).float()
    out["rewards"] = torch.randn(t, b, 1, generator=generator) * 0.5
    out["terminated"] = (torch.rand(t, b, 1, generator=generator) < 0.02).float()
    out["truncated"] = torch.zeros(t, b, 1)
    # the step after an end starts an episode (the first one is set by world_model_learning)
    out["is_first"] = torch.cat([torch.zeros(1, b, 1), out["terminated"][:-1]], dim=0)
    return out


@contextlib.contextmanager
def _phase_timers() -> Iterator[dict[str, list[float]]]:
    """Time the two halves of sheeprl's ``train`` (``world_model_learning`` and
    ``behaviour_learning``, module globals that ``train`` calls) while the block runs."""
    from sheeprl.algos.dreamer_v3 import dreamer_v3 as dv3

    times: dict[str, list[float]] = {"world_model_learning": [], "behaviour_learning": []}
    originals = {name: getattr(dv3, name) for name in times}

    def timed(name: str, fn: Any) -> Any:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            out = fn(*args, **kwargs)
            times[name].append(time.perf_counter() - t0)
            return out

        return wrapper

    for name, fn in originals.items():
        setattr(dv3, name, timed(name, fn))
    try:
        yield times
    finally:
        for name, fn in originals.items():
            setattr(dv3, name, fn)


def _n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


@contextlib.contextmanager
def _torch_settings(threads: int, matmul_precision: str, validate_args: bool) -> Iterator[None]:
    """sheeprl's process-wide settings (its ``run_algorithm``) for the run, restored after."""
    from torch.distributions import Distribution

    old = (
        torch.get_num_threads(),
        torch.get_float32_matmul_precision(),
        Distribution._validate_args,
    )
    torch.set_num_threads(threads)
    torch.set_float32_matmul_precision(matmul_precision)
    Distribution.set_default_validate_args(validate_args)
    try:
        yield
    finally:
        torch.set_num_threads(old[0])
        torch.set_float32_matmul_precision(old[1])
        Distribution.set_default_validate_args(old[2])


def sheeprl_grad_steps_per_s(
    obs_shapes: Mapping[str, Sequence[int]],
    action_dim: int,
    size: str = "XS",
    batch_size: int = 16,
    seq_len: int = 64,
    steps: int = 10,
    threads: int = 1,
    warmup: int = 2,
    overrides: Sequence[str] = (),
    seed: int = 0,
) -> dict[str, Any]:
    """Time ``steps`` full sheeprl DreamerV3 gradient steps (slow-critic EMA + ``train``:
    world model, actor, critic) after ``warmup`` untimed ones, on ``threads`` torch threads.

    Returns the median seconds per step and its inverse (``steps_per_s``), every timed step,
    the medians of its world-model and actor-critic halves, the sizes and recipe read from the
    composed config, parameter counts, and how far each model's weights moved (``updated``:
    max absolute change; all > 0 when the steps trained).
    """
    version = _require_sheeprl()
    if action_dim < 2:
        raise CompositionError(f"action_dim={action_dim}: a discrete action table needs >= 2.")
    if steps < 1 or warmup < 0 or threads < 1:
        raise CompositionError(
            f"steps={steps}, warmup={warmup}, threads={threads}: need steps >= 1, warmup >= 0, "
            "threads >= 1."
        )
    import gymnasium as gym
    import hydra
    from sheeprl.algos.dreamer_v3 import utils as dv3_utils
    from sheeprl.algos.dreamer_v3.agent import build_agent
    from sheeprl.algos.dreamer_v3.dreamer_v3 import train
    from sheeprl.algos.dreamer_v3.utils import Moments
    from sheeprl.cli import check_configs
    from sheeprl.utils.metric import MetricAggregator

    cfg = compose_config(obs_shapes, size, batch_size, seq_len, overrides)
    check_configs(cfg)
    cnn_keys = list(cfg.algo.cnn_keys.encoder)
    obs_space = gym.spaces.Dict(
        {
            k: gym.spaces.Box(
                0 if k in cnn_keys else -np.inf,
                255 if k in cnn_keys else np.inf,
                tuple(int(d) for d in s),
                np.uint8 if k in cnn_keys else np.float32,
            )
            for k, s in obs_shapes.items()
        }
    )
    actions_dim = (int(action_dim),)
    # sheeprl's CLI keeps only the aggregator's known metrics, and disables it at log_level 0
    metrics = cfg.metric.aggregator.metrics
    for k in set(metrics) - dv3_utils.AGGREGATOR_KEYS:
        metrics.pop(k)
    old_disabled = MetricAggregator.disabled
    MetricAggregator.disabled = cfg.metric.log_level == 0 or len(metrics) == 0
    try:
        with (
            _torch_settings(threads, cfg.float32_matmul_precision, cfg.distribution.validate_args),
            torch.random.fork_rng(),
        ):
            fabric = hydra.utils.instantiate(cfg.fabric, _convert_="all")
            fabric.launch()
            fabric.seed_everything(seed, verbose=False)
            world_model, actor, critic, target_critic, _player = build_agent(
                fabric, actions_dim, False, cfg, obs_space
            )
            # the optimizers and the moments exactly as sheeprl's `main` makes them
            a = cfg.algo
            world_opt = hydra.utils.instantiate(
                a.world_model.optimizer, params=world_model.parameters(), _convert_="all"
            )
            actor_opt = hydra.utils.instantiate(
                a.actor.optimizer, params=actor.parameters(), _convert_="all"
            )
            critic_opt = hydra.utils.instantiate(
                a.critic.optimizer, params=critic.parameters(), _convert_="all"
            )
            world_opt, actor_opt, critic_opt = fabric.setup_optimizers(
                world_opt, actor_opt, critic_opt
            )
            m = a.actor.moments
            moments = Moments(m.decay, m.max, m.percentile.low, m.percentile.high)
            aggregator = None
            if not MetricAggregator.disabled:
                aggregator = hydra.utils.instantiate(cfg.metric.aggregator, _convert_="all")

            gen = torch.Generator().manual_seed(seed)
            batches = [
                synthetic_batch(obs_shapes, cnn_keys, action_dim, batch_size, seq_len, gen)
                for _ in range(2)
            ]
            models = {"world_model": world_model, "actor": actor, "critic": critic}
            before = {
                n: [p.detach().clone() for p in mod.parameters()] for n, mod in models.items()
            }
            done = 0

            def step(batch: dict[str, torch.Tensor]) -> None:
                nonlocal done
                # sheeprl's `main`, before each `train`: the slow critic follows the critic
                if done % a.critic.per_rank_target_network_update_freq == 0:
                    tau = 1 if done == 0 else a.critic.tau
                    for cp, tcp in zip(
                        critic.module.parameters(), target_critic.parameters(), strict=True
                    ):
                        tcp.data.copy_(tau * cp.data + (1 - tau) * tcp.data)
                train(
                    fabric,
                    world_model,
                    actor,
                    critic,
                    target_critic,
                    world_opt,
                    actor_opt,
                    critic_opt,
                    # `train` writes is_first in place: each step gets its own copy
                    {k: v.clone() for k, v in batch.items()},
                    aggregator,
                    cfg,
                    False,
                    actions_dim,
                    moments,
                )
                done += 1

            warm_s = []
            for i in range(warmup):
                t0 = time.perf_counter()
                step(batches[i % 2])
                warm_s.append(time.perf_counter() - t0)
            step_s = []
            with _phase_timers() as phases:
                for i in range(steps):
                    t0 = time.perf_counter()
                    step(batches[i % 2])
                    step_s.append(time.perf_counter() - t0)
            updated = {
                n: max(
                    float((p.detach() - q).abs().max())
                    for p, q in zip(mod.parameters(), before[n], strict=True)
                )
                for n, mod in models.items()
            }
            wm = world_model
            params = {
                "encoder": _n_params(wm.encoder),
                "rssm": _n_params(wm.rssm),
                "decoder": _n_params(wm.observation_model),
                "reward": _n_params(wm.reward_model),
                "continue": _n_params(wm.continue_model),
                "world_model": _n_params(wm),
                "actor": _n_params(actor),
                "critic": _n_params(critic),
            }
    finally:
        MetricAggregator.disabled = old_disabled
    median = statistics.median(step_s)
    return {
        "library": "sheeprl",
        "version": version,
        "size": size,
        "obs_shapes": {k: list(map(int, s)) for k, s in obs_shapes.items()},
        "cnn_keys": cnn_keys,
        "mlp_keys": list(cfg.algo.mlp_keys.encoder),
        "action_dim": int(action_dim),
        "threads": threads,
        "steps": steps,
        "warmup": warmup,
        "overrides": list(overrides),
        "sec_per_step_median": median,
        "steps_per_s": 1.0 / median,
        "step_s": step_s,
        # the world model's update, and the actor's and critic's on the imagined trajectories
        "world_model_s_median": statistics.median(phases["world_model_learning"]),
        "actor_critic_s_median": statistics.median(phases["behaviour_learning"]),
        "warmup_s": warm_s,
        "sizes": sizes_of(cfg),
        "recipe": recipe_of(cfg),
        "params": params,
        "updated": updated,
    }


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(
        prog="python -m bench.dreamer_sheeprl",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--image", type=int, default=64, help="BEV side (a power of 2)")
    parser.add_argument("--channels", type=int, default=3, help="BEV channels")
    parser.add_argument("--vector", type=int, default=0, help="MLP vector size (0: none)")
    parser.add_argument("--actions", type=int, default=9, help="discrete actions")
    parser.add_argument("--size", default="XS", choices=SIZES)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--seq-len", type=int, default=64)
    parser.add_argument("--steps", type=int, default=10, help="timed gradient steps")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps first")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--override", nargs="*", default=[], help="sheeprl Hydra overrides, e.g. algo.horizon=5"
    )
    args = parser.parse_args(argv)
    shapes: dict[str, list[int]] = {}
    if args.channels > 0:
        shapes["bev"] = [args.channels, args.image, args.image]
    if args.vector > 0:
        shapes["state"] = [args.vector]
    from drivelab.config.cli import report_and_exit

    try:
        res = sheeprl_grad_steps_per_s(
            shapes,
            args.actions,
            size=args.size,
            batch_size=args.batch,
            seq_len=args.seq_len,
            steps=args.steps,
            threads=args.threads,
            warmup=args.warmup,
            overrides=args.override,
            seed=args.seed,
        )
    except DrivelabError as exc:
        report_and_exit(exc)
    print(json.dumps(res))
    sys.stdout.flush()
    return res


if __name__ == "__main__":
    main()
