"""On-disk expert episodes: one HDF5 file ("shard") per episode, written atomically.

Layout of ``<root>/shards/<scenario>/<episode_id>.h5``:

* one dataset per :data:`drivelab.schema.STEP_FIELDS` key, with that key's dtype and
  ``T`` (the episode length) as the first axis, plus the
  :data:`~drivelab.schema.OPTIONAL_STEP_FIELDS` it was collected with (``front``);
* file attributes ``episode_id``, ``scenario``, ``ability``, ``seed``, ``length``,
  ``outcome`` (a JSON object: success, crashed, timed_out, route_completion, ...),
  ``extra`` (JSON of any other metadata), ``drivelab_version``, ``schema_version`` and
  ``created``. Strings are HDF5 strings and dicts JSON: nothing is pickled, so a shard
  is readable from any language with an HDF5 library and loading one runs no code.

Storage choices, measured on real expert episodes (5 scenarios, 796 steps, 64x64 image,
6x64x64 BEV, 8 neighbours; raw 37 kB/step), one step = one 10 Hz frame:

======================  ==========  ==========================
codec, frames/chunk     bytes/step  5 random frames (1 window)
======================  ==========  ==========================
gzip 1, 1               1031        0.53 ms
**gzip 4, 1** (chosen)  **780**     **0.58 ms**
gzip 6, 1               657         0.74 ms
lzf, 1                  2488        0.46 ms
gzip 4, 4               663         1.06 ms
======================  ==========  ==========================

* frames (``image``, ``bev``) are chunked **one step per chunk**: a window reads ``K1 + 1``
  frames ``stride`` steps apart, so a larger chunk decompresses frames nobody asked for;
* the small per-step arrays (ego, pose, command, goal, action, neighbours) are one chunk
  per episode: the reader loads them whole (a few kB) once per opened episode;
* **gzip level 4**: ~48x smaller than raw, 3x smaller than lzf on these flat-coloured
  renders, reads about as fast as level 1, and deflate ships with every HDF5 build (lzf does not);
  the byte **shuffle** filter on float arrays, **fletcher32** checksums on every chunk (a
  corrupt chunk raises on read even when the whole-file sha256 is not checked), and the
  HDF5 1.10 file format, whose chunk index costs ~30% less space than the 1.8 B-tree.

A shard is written to a temp file in its final directory, fsync'ed, hashed and moved into
place with ``os.replace``: a crash never leaves half a shard under the real name.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import h5py
import numpy as np

import drivelab
from drivelab.errors import DataError, InputFileError
from drivelab.schema import COMMANDS, OPTIONAL_STEP_FIELDS, STEP_FIELDS

#: version of the shard layout (fields, dtypes, attributes); bump when a reader must change
SCHEMA_VERSION = 2  # 2: + perturbed (collection noise)
SHARD_DIR = "shards"
SUFFIX = ".h5"
COMPRESSION = "gzip"
COMPRESSION_LEVEL = 4
#: steps per chunk for the frame datasets (image, bev); see the module docstring
FRAME_CHUNK_STEPS = 1
FRAME_FIELDS = ("image", "bev", "front")
#: trailing shape after T of every STEP_FIELDS entry; None: any size (the same in one shard)
TRAILING_SHAPES: dict[str, tuple[int | None, ...]] = {
    "image": (3, None, None),
    "ego": (5,),
    "command": (),
    "goal_xy": (2,),
    "bev": (6, None, None),
    "action": (2,),
    "pose": (3,),
    "neighbours": (None, 7),
    "perturbed": (),
    "front": (3, None, None),  # OPTIONAL_STEP_FIELDS
    "label_waypoints": (None, 2),
    "label_mask": (None,),
    "labelled": (),
    "expert_driven": (),
}
#: every field a shard may hold: STEP_FIELDS always, OPTIONAL_STEP_FIELDS when collected
ALL_FIELDS: dict[str, tuple[str, str]] = {**STEP_FIELDS, **OPTIONAL_STEP_FIELDS}
if set(TRAILING_SHAPES) != set(ALL_FIELDS):  # keep this table in step with schema.py
    raise RuntimeError(
        f"drivelab.data.shards.TRAILING_SHAPES covers {sorted(TRAILING_SHAPES)} but "
        f"schema.STEP_FIELDS + OPTIONAL_STEP_FIELDS have {sorted(ALL_FIELDS)}: update "
        f"shards.py with the schema."
    )
REQUIRED_META = ("scenario", "ability", "seed", "outcome")
_SAFE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
RECOLLECT = (
    "Re-collect it: `python -m drivelab.collect` resumes and rewrites missing or corrupt "
    "episodes (`make collect`)."
)


@dataclass(frozen=True)
class ShardInfo:
    """What the manifest records about a written shard (``path`` is relative to the root)."""

    path: str
    sha256: str
    size: int
    length: int

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def episode_id(scenario: str, seed: int) -> str:
    """The deterministic id of the expert episode of ``scenario`` collected with ``seed``."""
    return f"{scenario}-{int(seed):05d}"


def shard_relpath(scenario: str, episode: str) -> str:
    """Where the shard of ``episode`` lives below the dataset root (POSIX separators)."""
    return f"{SHARD_DIR}/{scenario}/{episode}{SUFFIX}"


def sha256_file(path: Path | str, block: int = 1 << 20) -> str:
    """Hex sha256 of the file's bytes, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(block):
            digest.update(chunk)
    return digest.hexdigest()


def _json_default(value: Any) -> Any:
    """JSON for numpy scalars/arrays in metadata (collectors hand over np.bool_, np.float32)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def to_json(value: Any, what: str) -> str:
    """``value`` as compact, key-sorted JSON, or a DataError naming ``what`` could not be."""
    try:
        return json.dumps(value, sort_keys=True, default=_json_default)
    except (TypeError, ValueError) as exc:
        raise DataError(f"{what} must be JSON serialisable (no pickling): {exc}.") from exc


def _check_arrays(episode: str, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Arrays cast to the STEP_FIELDS dtypes, after checking keys, ranks and one shared T
    (OPTIONAL_STEP_FIELDS too, where present)."""
    missing = [k for k in STEP_FIELDS if k not in arrays]
    unknown = [k for k in arrays if k not in ALL_FIELDS]
    if missing or unknown:
        raise DataError(
            f"Episode {episode}: arrays must have exactly the STEP_FIELDS keys; missing "
            f"{missing}, unknown {unknown} (see drivelab.schema.STEP_FIELDS)."
        )
    out: dict[str, np.ndarray] = {}
    length = None
    for name, (desc, dtype) in ALL_FIELDS.items():
        if name not in arrays:  # an optional field this episode was not collected with
            continue
        arr = np.asarray(arrays[name])
        want = np.dtype(dtype)
        if arr.dtype != want and not np.can_cast(arr.dtype, want, casting="same_kind"):
            raise DataError(
                f"Episode {episode}: '{name}' has dtype {arr.dtype}, expected {want} ({desc})."
            )
        if want == np.uint8 and arr.dtype != want:
            raise DataError(
                f"Episode {episode}: '{name}' must already be uint8 0..255, got {arr.dtype}."
            )
        trailing = TRAILING_SHAPES[name]
        shape_ok = arr.ndim == 1 + len(trailing) and all(
            w is None or w == s for w, s in zip(trailing, arr.shape[1:], strict=False)
        )
        if not shape_ok:
            raise DataError(f"Episode {episode}: '{name}' has shape {arr.shape}, expected {desc}.")
        if length is None:
            length = arr.shape[0]
        elif arr.shape[0] != length:
            raise DataError(
                f"Episode {episode}: '{name}' has {arr.shape[0]} steps, 'image' "
                f"has {length}: every field needs one entry per step."
            )
        out[name] = np.ascontiguousarray(arr, dtype=want)
    if not length:
        raise DataError(f"Episode {episode} has no steps; nothing to write.")
    command = out["command"]
    if command.min() < 0 or command.max() >= len(COMMANDS):
        raise DataError(
            f"Episode {episode}: 'command' must index COMMANDS {COMMANDS}, got "
            f"values in [{command.min()}, {command.max()}]."
        )
    return out


def _check_meta(episode: str, meta: dict[str, Any]) -> dict[str, Any]:
    """The metadata with its required keys checked (outcome must carry a bool success)."""
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise DataError(f"Episode {episode}: meta is missing {missing} (needs {REQUIRED_META}).")
    if meta.get("episode_id", episode) != episode:
        raise DataError(f"Episode {episode}: meta says episode_id={meta['episode_id']!r}.")
    outcome = meta["outcome"]
    if not isinstance(outcome, dict) or not isinstance(outcome.get("success"), (bool, np.bool_)):
        raise DataError(
            f"Episode {episode}: meta['outcome'] must be a dict with a bool 'success' (failed "
            f"expert episodes must be flagged), got {outcome!r}."
        )
    return meta


def _write_field(h5: h5py.File, name: str, arr: np.ndarray) -> None:
    """One STEP_FIELDS dataset: frames chunked per step, small arrays one chunk per episode."""
    steps = FRAME_CHUNK_STEPS if name in FRAME_FIELDS else arr.shape[0]
    chunks = (min(steps, arr.shape[0]), *arr.shape[1:])
    if 0 in chunks:  # e.g. zero neighbours: HDF5 cannot chunk an empty axis
        h5.create_dataset(name, data=arr)
        return
    h5.create_dataset(
        name,
        data=arr,
        chunks=chunks,
        compression=COMPRESSION,
        compression_opts=COMPRESSION_LEVEL if COMPRESSION == "gzip" else None,
        shuffle=arr.dtype.kind == "f",
        fletcher32=True,
    )


def _fsync_dir(path: Path) -> None:
    """fsync a directory so a rename inside it survives a power cut (no-op where unsupported)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_episode(
    root: Path | str, episode_id: str, arrays: dict[str, np.ndarray], meta: dict[str, Any]
) -> ShardInfo:
    """Write one episode's shard atomically and return its :class:`ShardInfo`.

    ``arrays``: every STEP_FIELDS key with T steps; ``meta``: scenario, ability, seed,
    outcome (dict with a bool ``success``) and optionally more JSON-able keys (kept as
    ``extra``). An existing shard of the same episode is replaced only once the new one is
    complete, so an interrupted rewrite leaves the old file intact.
    """
    if not _SAFE_ID.match(episode_id):
        raise DataError(f"Episode id {episode_id!r} must be a plain file name ([A-Za-z0-9_.-]).")
    data = _check_arrays(episode_id, arrays)
    meta = _check_meta(episode_id, meta)
    scenario = str(meta["scenario"])
    if not _SAFE_ID.match(scenario):
        raise DataError(f"Episode {episode_id}: scenario {scenario!r} must be a plain name.")
    root = Path(root)
    rel = shard_relpath(scenario, episode_id)
    final = root / rel
    final.parent.mkdir(parents=True, exist_ok=True)
    length = int(data["image"].shape[0])
    extra = {k: v for k, v in meta.items() if k not in (*REQUIRED_META, "episode_id")}
    attrs = {
        "episode_id": episode_id,
        "scenario": scenario,
        "ability": str(meta["ability"]),
        "seed": int(meta["seed"]),
        "length": length,
        "outcome": to_json(meta["outcome"], f"Episode {episode_id}: outcome"),
        "extra": to_json(extra, f"Episode {episode_id}: meta"),
        "drivelab_version": drivelab.__version__,
        "schema_version": SCHEMA_VERSION,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    fd, tmp_name = tempfile.mkstemp(dir=final.parent, prefix=f".{final.name}.", suffix=".tmp")
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        with h5py.File(tmp, "w", libver=("v110", "v110"), track_order=True) as h5:
            for key, value in attrs.items():
                h5.attrs[key] = value
            for name, arr in data.items():
                _write_field(h5, name, arr)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        digest = sha256_file(tmp)
        size = tmp.stat().st_size
        os.replace(tmp, final)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(final.parent)
    return ShardInfo(path=rel, sha256=digest, size=size, length=length)


def _attr(h5: h5py.File, key: str) -> Any:
    value = h5.attrs[key]
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _meta_of(h5: h5py.File) -> dict[str, Any]:
    """The file attributes as plain Python values (outcome and extra decoded from JSON)."""
    meta = {key: _attr(h5, key) for key in h5.attrs}
    for key in ("outcome", "extra"):
        if key in meta:
            meta[key] = json.loads(meta[key])
    return meta


def _corrupt(path: Path | str, what: str) -> DataError:
    return InputFileError(f"Shard {path} is unusable: {what}. {RECOLLECT}")


def open_shard(path: Path | str, **kwargs: Any) -> h5py.File:
    """The shard opened read-only, or a DataError naming it if HDF5 cannot open it."""
    p = Path(path)
    if p.is_dir():
        raise InputFileError(f"Shard {p} is a directory, not a file. {RECOLLECT}")
    if p.is_file() and p.stat().st_size == 0:
        raise InputFileError(
            f"Shard {p} is empty (0 bytes): its collection was killed while writing it. {RECOLLECT}"
        )
    try:
        return h5py.File(path, "r", **kwargs)
    except FileNotFoundError as exc:
        raise _corrupt(path, "the file does not exist") from exc
    except OSError as exc:
        raise _corrupt(path, f"HDF5 cannot open it (truncated or not an HDF5 file: {exc})") from exc


def check_structure(h5: h5py.File, path: Path | str, length: int | None = None) -> dict[str, Any]:
    """The shard's metadata after checking version, fields, dtypes and per-step lengths."""
    try:
        meta = _meta_of(h5)
    except (OSError, ValueError, KeyError) as exc:
        raise _corrupt(path, f"its attributes cannot be read ({exc})") from exc
    missing_attrs = [
        k for k in ("episode_id", "length", "schema_version", "outcome") if k not in meta
    ]
    if missing_attrs:
        raise _corrupt(path, f"attributes {missing_attrs} are missing")
    if meta["schema_version"] != SCHEMA_VERSION:
        raise _corrupt(
            path,
            f"it has shard schema v{meta['schema_version']}, this drivelab reads v{SCHEMA_VERSION}",
        )
    if length is not None and meta["length"] != length:
        raise _corrupt(path, f"it holds {meta['length']} steps, the manifest says {length}")
    for name, (desc, dtype) in ALL_FIELDS.items():
        if name not in h5:
            if name in OPTIONAL_STEP_FIELDS:
                continue
            raise _corrupt(path, f"field '{name}' ({desc}) is missing")
        ds = h5[name]
        if ds.dtype != np.dtype(dtype) or ds.ndim != 1 + len(TRAILING_SHAPES[name]):
            raise _corrupt(path, f"field '{name}' is {ds.dtype}{ds.shape}, expected {dtype} {desc}")
        if ds.shape[0] != meta["length"]:
            raise _corrupt(
                path,
                f"field '{name}' has {ds.shape[0]} steps, the shard's length "
                f"attribute says {meta['length']}",
            )
    return meta


def verify_shard(
    path: Path | str,
    sha256: str | None = None,
    *,
    size: int | None = None,
    length: int | None = None,
    read_data: bool = False,
) -> dict[str, Any]:
    """Check one shard and return its metadata; raise DataError naming the file otherwise.

    Checks, cheapest first: the file exists, its ``size`` (if given), HDF5 can open it,
    every STEP_FIELDS dataset is present with the right dtype and ``length`` steps, the
    whole-file ``sha256`` (if given) and, with ``read_data``, that every chunk decodes
    (gzip + fletcher32 checksums catch corrupt chunks).
    """
    path = Path(path)
    if not path.is_file():
        raise _corrupt(path, "the file does not exist")
    actual_size = path.stat().st_size
    if size is not None and actual_size != size:
        raise _corrupt(
            path, f"it is {actual_size} bytes, the manifest says {size} (truncated or rewritten)"
        )
    with open_shard(path) as h5:
        meta = check_structure(h5, path, length)
        if read_data:
            for name in (n for n in ALL_FIELDS if n in h5):
                try:
                    h5[name][...]
                except OSError as exc:
                    raise _corrupt(path, f"field '{name}' does not decode ({exc})") from exc
    if sha256 is not None:
        digest = sha256_file(path)
        if digest != sha256:
            raise _corrupt(
                path,
                f"its sha256 is {digest[:12]}..., the manifest says "
                f"{sha256[:12]}... (the bytes changed after it was written)",
            )
    return meta


def read_meta(path: Path | str) -> dict[str, Any]:
    """The shard's attributes (episode_id, scenario, ability, seed, length, outcome, ...)."""
    with open_shard(path) as h5:
        return _meta_of(h5)


def read_episode(
    path: Path | str, fields: tuple[str, ...] | None = None
) -> tuple[dict[str, np.ndarray], dict]:
    """All (or ``fields``) arrays of a shard in memory, plus its metadata: for tools and tests.

    Training reads windows lazily through :class:`drivelab.data.episodes.EpisodeSource`.
    """
    with open_shard(path) as h5:
        meta = check_structure(h5, path)
        try:
            names = fields or tuple(n for n in ALL_FIELDS if n in h5)
            arrays = {name: h5[name][...] for name in names}
        except OSError as exc:
            raise _corrupt(path, f"its data does not decode ({exc})") from exc
    return arrays, meta
