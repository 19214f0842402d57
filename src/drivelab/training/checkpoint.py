"""Checkpoints: safe loading (``weights_only=True``) and rebuilding a model from one.

Every checkpoint drivelab writes holds only tensors and plain containers (the model config
and data spec are saved as plain dicts), so it loads without unpickling code.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any

import torch

from drivelab.compose import build_component
from drivelab.errors import CompositionError, DataError, InputFileError
from drivelab.files import expect_file
from drivelab.training.imitation import ImitationModule
from drivelab.training.reinforcement import ReinforcementModule

#: what to do with a checkpoint that cannot be used (every checkpoint error ends with it)
CKPT_FIX = (
    "pass the path of a .ckpt file drivelab wrote (<run dir>/checkpoints/last.ckpt or "
    "best.ckpt); a damaged one in a run dir: delete it and re-run (training resumes from "
    "the other checkpoint, or starts over)."
)


def _first_line(exc: BaseException) -> str:
    """The first sentence of ``exc``'s message (torch's run to paragraphs), or its type."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    first = lines[0] if lines else ""
    cut = first.find(". ")
    return (first[: cut + 1] if 0 < cut < 200 else first[:200]) or type(exc).__name__


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """``torch.load(path, weights_only=True)`` with one :class:`InputFileError` for every
    file that is no drivelab checkpoint: missing, a directory, empty (a run killed while
    saving), truncated, random bytes, another zip or pickle, a checkpoint of something else."""
    p = expect_file(path, "Checkpoint", CKPT_FIX)
    size = p.stat().st_size
    if size == 0:
        raise InputFileError(
            f"Checkpoint {p} is empty (0 bytes): a run was killed while writing it, or the "
            f"disk was full. {CKPT_FIX[0].upper()}{CKPT_FIX[1:]}"
        )
    try:
        ckpt = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - truncated zip, foreign pickle, random bytes, ...
        kind = "a zip archive" if zipfile.is_zipfile(p) else "no zip archive"
        raise InputFileError(
            f"Checkpoint {p} ({size} bytes, {kind}) cannot be read safely "
            f"(weights_only=True): {type(exc).__name__}: {_first_line(exc)}. It is truncated, "
            f"corrupt or not a drivelab checkpoint: {CKPT_FIX}"
        ) from exc
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt:
        what = f"a {type(ckpt).__name__}" if not isinstance(ckpt, dict) else "no state_dict"
        raise InputFileError(
            f"Checkpoint {p} holds {what}: it is a torch file but not a drivelab/Lightning "
            f"checkpoint. {CKPT_FIX[0].upper()}{CKPT_FIX[1:]}"
        )
    if not isinstance(ckpt["state_dict"], dict):
        raise InputFileError(
            f"Checkpoint {p} has a state_dict that is a {type(ckpt['state_dict']).__name__}, "
            f"not a mapping of tensors: not a drivelab checkpoint. "
            f"{CKPT_FIX[0].upper()}{CKPT_FIX[1:]}"
        )
    hp = ckpt.get("hyper_parameters")
    if hp is not None and not isinstance(hp, dict):
        raise InputFileError(
            f"Checkpoint {p} has hyper_parameters that are a {type(hp).__name__}, not a "
            f"mapping: not a drivelab checkpoint. {CKPT_FIX[0].upper()}{CKPT_FIX[1:]}"
        )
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
    try:
        module.load_state_dict(ckpt["state_dict"])
    except RuntimeError as exc:
        raise InputFileError(
            f"Checkpoint {path} does not fit the model its hyper-parameters describe "
            f"({_first_line(exc)}): it was altered, or written by another drivelab version. "
            f"{CKPT_FIX[0].upper()}{CKPT_FIX[1:]}"
        ) from exc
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
