"""Checkpoints: safe loading (``weights_only=True``) and rebuilding a model from one.

Every checkpoint drivelab writes holds only tensors and plain containers (the model config
and data spec are saved as plain dicts), so it loads without unpickling code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from drivelab.compose import build_component
from drivelab.errors import CompositionError, DataError
from drivelab.training.imitation import ImitationModule
from drivelab.training.reinforcement import ReinforcementModule


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """``torch.load(path, weights_only=True)`` with errors that say what is wrong."""
    p = Path(path)
    if not p.is_file():
        raise DataError(f"Checkpoint {p} does not exist: pass the path of a .ckpt file.")
    try:
        ckpt = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - truncated zip, foreign pickle, ...
        raise DataError(
            f"Checkpoint {p} ({p.stat().st_size} bytes) cannot be read safely "
            f"(weights_only=True): {type(exc).__name__}: {str(exc).splitlines()[0][:300]}. "
            f"It is truncated, corrupt or not a drivelab checkpoint: delete it and re-run "
            f"(training resumes from the other checkpoint, or starts over)."
        ) from exc
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt:
        raise DataError(f"Checkpoint {p} has no state_dict: not a drivelab/Lightning checkpoint.")
    return ckpt


def verify_checkpoint(path: str | Path) -> None:
    """Raise a DataError unless ``path`` is a readable checkpoint (before resuming from it)."""
    load_checkpoint(path)


def load_model(path: str | Path, planner_overrides: dict[str, Any] | None = None):
    """Rebuild the :class:`drivelab.training.imitation.ImitationModule` saved in ``path``.

    ``planner_overrides`` (``eval.planner_overrides``): inference-time arguments of the
    planner, passed to its ``set_inference(**kwargs)`` (e.g. the diffusion planner's number
    of proposals), so one checkpoint serves several evaluation rows."""
    ckpt = load_checkpoint(path)
    hp = ckpt.get("hyper_parameters") or {}
    if "rl" in hp:  # a policy trained by drivelab.rl (drivelab.training.reinforcement)
        return _load_policy(path, ckpt, planner_overrides)
    missing = [k for k in ("model", "spec", "optimizer") if k not in hp]
    if missing:
        raise DataError(f"Checkpoint {path} lacks hyper-parameters {missing}: not from drivelab.")
    module = ImitationModule(model=hp["model"], spec=hp["spec"], optimizer=hp["optimizer"])
    module.load_state_dict(ckpt["state_dict"])
    module.eval()
    if planner_overrides:
        planner = module.model.planner
        setter = getattr(planner, "set_inference", None)
        if not callable(setter):
            raise CompositionError(
                f"eval.planner_overrides={dict(planner_overrides)} but planner "
                f"'{hp['model']['planner'].get('name')}' has no inference-time arguments "
                f"(no set_inference method): drop eval.planner_overrides."
            )
        try:
            setter(**dict(planner_overrides))
        except TypeError as exc:
            raise CompositionError(f"eval.planner_overrides: {exc}") from exc
    return module


def _load_policy(path: str | Path, ckpt: dict[str, Any], planner_overrides: dict | None):
    """The :class:`drivelab.training.reinforcement.ReinforcementModule` of an RL checkpoint."""
    if planner_overrides:
        raise CompositionError(
            f"eval.planner_overrides={dict(planner_overrides)} but {path} is an RL policy, "
            f"which has no inference-time arguments: drop eval.planner_overrides."
        )
    hp = ckpt["hyper_parameters"]
    module = ReinforcementModule(model=hp["model"], rl=hp["rl"], predictor=hp.get("predictor"))
    try:
        module.load_state_dict(ckpt["state_dict"])
    except RuntimeError as exc:
        raise DataError(
            f"Checkpoint {path} does not fit the policy its hyper-parameters describe: "
            f"{str(exc).splitlines()[0]}"
        ) from exc
    return module.eval()


def load_predictor(path: str | Path):
    """Rebuild the trajectory predictor (entry-point group ``drivelab.predictors``) saved in
    ``path``: ``hyper_parameters.predictor`` is its config (``name`` + arguments), the
    ``state_dict`` its weights (a Lightning checkpoint's ``predictor.`` prefix is stripped).
    Returned in eval mode; the track settings it was trained on are checked by the caller
    against ``hyper_parameters.track`` (steps, in, out)."""
    ckpt = load_checkpoint(path)
    hp = ckpt.get("hyper_parameters") or {}
    node = hp.get("predictor")
    if not isinstance(node, dict) or "name" not in node:
        raise DataError(
            f"Checkpoint {path} has no hyper_parameters.predictor: it is not a trajectory "
            f"predictor's checkpoint (train one with `make stf-predictor`)."
        )
    predictor = build_component("predictor", dict(node))
    state = {
        (k[len("predictor.") :] if k.startswith("predictor.") else k): v
        for k, v in ckpt["state_dict"].items()
    }
    try:
        predictor.load_state_dict(state)
    except RuntimeError as exc:
        raise DataError(
            f"Checkpoint {path} does not fit predictor {node['name']!r} built from its own "
            f"hyper-parameters: {str(exc).splitlines()[0]}"
        ) from exc
    return predictor.eval()
