"""``model.compile``: torch.compile of a composed model's components, in place.

``model.compile`` is ``false`` (the default), ``true`` (torch.compile's defaults: inductor,
which on a CPU needs a C++ compiler) or a mapping of torch.compile's own arguments
(:data:`COMPILE_ARGS`, e.g. ``{backend: aot_eager}`` or ``{mode: max-autotune}``). Each
component's ``forward`` is compiled in place (``nn.Module.compile``), so parameter names, and
with them checkpoints, stay those of the eager model; a component may name other modules
to compile instead (``compile_targets()``: an RL planner's networks, whose ``act`` and
``update`` call them rather than its ``forward``). Graph breaks fall back to eager code.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from torch import nn

from drivelab.errors import CompositionError

#: the torch.compile arguments ``model.compile`` may set
COMPILE_ARGS = ("backend", "mode", "dynamic", "fullgraph", "options")


def compile_options(value: Any, where: str = "model.compile") -> dict[str, Any] | None:
    """torch.compile's keyword arguments for a ``model.compile`` value; None: eager."""
    if value is None or value is False:
        return None
    if value is True:
        return {}
    if isinstance(value, Mapping):
        opts = dict(value)
        unknown = sorted(set(opts) - set(COMPILE_ARGS))
        if unknown:
            raise CompositionError(
                f"{where} has unknown key(s) {unknown}: it takes true, false or torch.compile's "
                f"arguments {list(COMPILE_ARGS)} (e.g. {where}={{backend:aot_eager}})."
            )
        return {k: v for k, v in opts.items() if v is not None}
    raise CompositionError(
        f"{where}={value!r}: use true, false or a mapping of torch.compile's arguments "
        f"{list(COMPILE_ARGS)}."
    )


def compile_targets(part: nn.Module) -> list[nn.Module]:
    """The modules of ``part`` whose forward is compiled: its own ``compile_targets()``, or
    ``part`` itself."""
    hook = getattr(part, "compile_targets", None)
    return list(hook()) if callable(hook) else [part]


def compile_components(parts: Iterable[nn.Module], value: Any, where: str = "model.compile") -> int:
    """Compile every target of ``parts`` in place when ``value`` asks for it; the count."""
    opts = compile_options(value, where)
    if opts is None:
        return 0
    n = 0
    for part in parts:
        for module in compile_targets(part):
            module.compile(**opts)
            n += 1
    return n
