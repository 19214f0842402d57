"""The dataset manifest: ``<root>/manifest.json`` lists every expert episode and its shard.

It holds the dataset-level facts a reader must agree with (drivelab and shard schema
versions, image and BEV size, the label horizon and rate, when and with which collection
config it was made) and one record per episode: id, scenario, ability, seed, length,
outcome (always with an explicit bool ``success``), split, shard path, sha256 and size.

Design points:

* **Deterministic ids and splits.** Ids are ``f"{scenario}-{seed:05d}"``; an episode is in
  ``val`` when a hash of its id falls below ``val_fraction`` (default 0.05, Bench2Drive's
  950/50 per scenario in expectation). The split is a pure function of the id, so resuming a
  collection or adding seeds never moves an episode between splits.
* **Failed expert episodes are kept, flagged and excluded.** Every record must carry
  ``outcome.success``; :meth:`Manifest.episodes` leaves failures out unless asked.
* **Resumable.** :meth:`Manifest.missing` names the planned ids without a verified shard;
  the collector writes those shards, :meth:`add` s their records and :meth:`save` s.
* **One writer.** Saves are atomic (temp file + ``os.replace``) but not merged: parallel
  collection workers write shards and hand their :class:`ShardInfo` back to the single
  process that owns the manifest.
* **Sharded collection** (``collect.shard=I/N``, :class:`ShardSpec`): shard ``I`` of ``N``
  collects every N-th planned episode and owns its own part manifest,
  ``parts/manifest-I-of-N.json`` (a :class:`Manifest` with another ``name``), so shards on
  other processes or machines never write one file; :func:`merge_parts` checks that every
  planned episode is on disk and writes the one ``manifest.json``.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import drivelab
from drivelab.data.shards import RECOLLECT, SCHEMA_VERSION, ShardInfo, verify_shard
from drivelab.errors import DataError, DrivelabError
from drivelab.files import read_json_file
from drivelab.runs import to_plain, write_json_atomic
from drivelab.schema import SIM_HZ, WAYPOINT_DT, WAYPOINT_STEPS

MANIFEST_NAME = "manifest.json"
#: where the part manifests of a sharded collection live, below the dataset root
PARTS_DIR = "parts"
FORMAT = "drivelab-expert-episodes"
SPLITS = ("train", "val")
#: how training labels are derived from the stored poses (recorded in the manifest)
LABELS = {
    "waypoint_dt": WAYPOINT_DT,
    "waypoint_steps": WAYPOINT_STEPS,
    "sim_hz": SIM_HZ,
    "frame": "ego: x forward, y left, metres",
}


@dataclass(frozen=True)
class ShardSpec:
    """Shard ``index`` of ``count`` (``collect.shard`` / ``eval.shard``, written ``I/N``):
    items ``index, index + N, ...`` of a stably ordered plan. A stride rather than blocks,
    so every shard gets a mix of scenarios (and so of episode lengths)."""

    index: int
    count: int

    @classmethod
    def parse(cls, value: Any, key: str = "shard") -> ShardSpec | None:
        """``"I/N"`` -> a ShardSpec; None or ``""`` -> None (no sharding); else a
        DrivelabError saying what a spec looks like."""
        if value is None or (isinstance(value, str) and not value.strip()):
            return None
        text = str(value).strip()
        index, sep, count = text.partition("/")
        try:
            spec = cls(int(index), int(count)) if sep else None
        except ValueError:
            spec = None
        if spec is None or spec.count < 1 or not 0 <= spec.index < spec.count:
            raise DrivelabError(
                f"{key}={value!r} is not a shard: write I/N with 0 <= I < N, e.g. {key}=0/2 "
                f"and {key}=1/2 for two shards (a multirun: {key}=0/2,1/2), or leave it "
                f"unset for one process."
            )
        return spec

    def take(self, items: Iterable[Any]) -> list[Any]:
        """This shard's items of ``items`` (their order kept)."""
        return list(items)[self.index :: self.count]

    def owner(self, position: int) -> int:
        """The shard index that owns the item at ``position`` of the plan."""
        return position % self.count

    @property
    def tag(self) -> str:
        """``I-of-N``: the part files' name stem."""
        return f"{self.index}-of-{self.count}"

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"


def part_name(spec: ShardSpec) -> str:
    """The part manifest of collection shard ``spec``, relative to the dataset root."""
    return f"{PARTS_DIR}/manifest-{spec.tag}.json"


def split_for(episode_id: str, val_fraction: float) -> str:
    """``"val"`` for a stable ``val_fraction`` of ids (sha256 of the id), else ``"train"``."""
    bucket = int.from_bytes(hashlib.sha256(episode_id.encode()).digest()[:8], "big") / 2**64
    return "val" if bucket < val_fraction else "train"


@dataclass
class EpisodeRecord:
    """One episode in the manifest; ``shard`` is relative to the dataset root."""

    episode_id: str
    scenario: str
    ability: str
    seed: int
    length: int
    outcome: dict[str, Any]
    split: str
    shard: str
    sha256: str
    size: int

    @property
    def success(self) -> bool:
        return bool(self.outcome["success"])

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str) -> EpisodeRecord:
        try:
            record = cls(**{k: data[k] for k in cls.__dataclass_fields__})
        except (KeyError, TypeError) as exc:
            raise DataError(
                f"{where}: an episode record is malformed ({exc!r}): "
                f"{dict(data) if isinstance(data, Mapping) else data!r}."
            ) from exc
        record.validate(where)
        return record

    def validate(self, where: str) -> None:
        """Raise DataError unless the split is known and ``outcome.success`` is a bool."""
        if self.split not in SPLITS:
            raise DataError(
                f"{where}: episode {self.episode_id} has split {self.split!r}, "
                f"expected one of {SPLITS}."
            )
        if not isinstance(self.outcome, dict) or not isinstance(self.outcome.get("success"), bool):
            raise DataError(
                f"{where}: episode {self.episode_id} has no bool outcome.success "
                f"({self.outcome!r}); every episode must say whether the expert succeeded."
            )


@dataclass
class Manifest:
    """The manifest of the dataset at ``root``; create one, or :meth:`load` it from disk."""

    root: Path
    image_size: tuple[int, int]
    bev_size: tuple[int, int]
    horizon: int
    collection: dict[str, Any] = field(default_factory=dict)
    val_fraction: float = 0.05
    labels: dict[str, Any] = field(default_factory=lambda: dict(LABELS))
    created: str = field(
        default_factory=lambda: datetime.now(timezone.utc).isoformat(timespec="seconds")
    )
    drivelab_version: str = drivelab.__version__
    schema_version: int = SCHEMA_VERSION
    records: dict[str, EpisodeRecord] = field(default_factory=dict)
    #: the file below ``root``: ``manifest.json``, or a collection shard's part manifest
    name: str = MANIFEST_NAME

    def __post_init__(self) -> None:
        self.root = Path(self.root)
        self.image_size = _pair(self.image_size)
        self.bev_size = _pair(self.bev_size)
        self.horizon = int(self.horizon)
        self.val_fraction = float(self.val_fraction)
        if not 0.0 <= self.val_fraction < 1.0:
            raise DataError(f"val_fraction={self.val_fraction} must be in [0, 1).")

    @property
    def path(self) -> Path:
        return self.root / self.name

    # ---- reading and writing -------------------------------------------------------------

    @classmethod
    def load(cls, root: Path | str, name: str = MANIFEST_NAME) -> Manifest:
        """The manifest at ``root`` (``name``: a part manifest instead), or a DataError
        saying how to make or repair it."""
        root = Path(root)
        path = root / name
        if not path.exists() and not path.is_symlink():
            raise DataError(
                f"No expert dataset at {root}: {path} does not exist. Collect it first with "
                f"`make collect` (python -m drivelab.collect), or point data.source.root at "
                f"an existing dataset."
            )
        data = read_json_file(
            path,
            "The dataset manifest",
            "restore it from a backup or move it aside and re-run `make collect`, which "
            "rewrites it from the shards it verifies.",
        )
        if data.get("format") != FORMAT:
            raise DataError(f"{path} is not a drivelab expert manifest (format != {FORMAT!r}).")
        if data.get("schema_version") != SCHEMA_VERSION:
            raise DataError(
                f"{path} describes shard schema v{data.get('schema_version')}; this drivelab "
                f"reads v{SCHEMA_VERSION}. Re-collect the dataset with `make collect`."
            )
        try:
            manifest = cls(
                root=root,
                image_size=data["image_size"],
                bev_size=data["bev_size"],
                horizon=data["horizon"],
                collection=data.get("collection") or {},
                val_fraction=data.get("val_fraction", 0.05),
                labels=data.get("labels") or dict(LABELS),
                created=data["created"],
                drivelab_version=data["drivelab_version"],
                schema_version=data["schema_version"],
                name=name,
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(f"{path} lacks a dataset field or has a bad one ({exc!r}).") from exc
        episodes = data.get("episodes", [])
        if not isinstance(episodes, list):
            raise DataError(f"{path}: 'episodes' is a {type(episodes).__name__}, not a list.")
        for item in episodes:
            record = EpisodeRecord.from_dict(item, str(path))
            manifest.records[record.episode_id] = record
        return manifest

    @classmethod
    def load_or_create(cls, root: Path | str, name: str = MANIFEST_NAME, **fields: Any) -> Manifest:
        """Resume the manifest at ``root`` (its fields must match ``fields``) or start one."""
        root = Path(root)
        if not (root / name).exists():  # a directory in its place: load says so
            return cls(root=root, name=name, **fields)
        manifest = cls.load(root, name)
        fresh = cls(root=root, name=name, **fields)
        for key in ("image_size", "bev_size", "horizon", "val_fraction", "labels"):
            if key in fields and getattr(fresh, key) != getattr(manifest, key):
                raise DataError(
                    f"{manifest.path} was collected with {key}={getattr(manifest, key)}, this "
                    f"collection asks for {key}={getattr(fresh, key)}: use another data "
                    f"directory rather than mixing the two in one dataset."
                )
        old_noise = (manifest.collection or {}).get("noise")
        new_noise = (fields.get("collection") or {}).get("noise")
        if old_noise is not None and new_noise is not None and old_noise != new_noise:
            raise DataError(
                f"{manifest.path} was collected with collect.noise={old_noise}, this collection "
                f"asks for collect.noise={new_noise} (conf/collect/default.yaml): collect into "
                f"another data directory (data.root=...), or move this one aside, rather than "
                f"mixing the two in one dataset."
            )
        return manifest

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "schema_version": self.schema_version,
            "drivelab_version": self.drivelab_version,
            "created": self.created,
            "image_size": list(self.image_size),
            "bev_size": list(self.bev_size),
            "horizon": self.horizon,
            "labels": self.labels,
            "val_fraction": self.val_fraction,
            "collection": self.collection,
            "episodes": [self.records[k].as_dict() for k in sorted(self.records)],
        }

    def save(self) -> None:
        """Write ``manifest.json`` atomically (a crash leaves the previous version)."""
        write_json_atomic(self.path, self.to_dict())

    # ---- episodes ----------------------------------------------------------------------

    def split_for(self, episode_id: str) -> str:
        """The split of ``episode_id`` under this manifest's ``val_fraction``."""
        return split_for(episode_id, self.val_fraction)

    def record(
        self, info: ShardInfo, meta: Mapping[str, Any], episode_id: str | None = None
    ) -> EpisodeRecord:
        """The record of a shard just written by ``write_episode(root, id, arrays, meta)``."""
        eid = episode_id or meta.get("episode_id") or Path(info.path).stem
        outcome = dict(meta["outcome"])
        outcome["success"] = _bool(outcome.get("success"), eid)
        return EpisodeRecord(
            episode_id=eid,
            scenario=str(meta["scenario"]),
            ability=str(meta["ability"]),
            seed=int(meta["seed"]),
            length=info.length,
            outcome=json.loads(json.dumps(outcome, default=_json_default)),
            split=self.split_for(eid),
            shard=info.path,
            sha256=info.sha256,
            size=info.size,
        )

    def add(self, record: EpisodeRecord | Mapping[str, Any]) -> None:
        """Add (or replace, for a re-collected episode) a record; call :meth:`save` after.

        ``record`` is an :class:`EpisodeRecord` (see :meth:`record`) or the mapping
        ``{**meta, **shard_info.as_dict()}`` a collection worker returns; its split is then
        assigned here by the manifest's rule.
        """
        if not isinstance(record, EpisodeRecord):
            item = dict(record)
            info = ShardInfo(
                path=item["path"],
                sha256=item["sha256"],
                size=int(item["size"]),
                length=int(item["length"]),
            )
            record = self.record(info, item, item.get("episode_id"))
        record.validate(str(self.path))
        if record.split != self.split_for(record.episode_id):
            raise DataError(
                f"Episode {record.episode_id} is marked {record.split!r} but the manifest's "
                f"split rule puts it in {self.split_for(record.episode_id)!r}; build records "
                f"with Manifest.record() so splits never drift."
            )
        self.records[record.episode_id] = record

    def episodes(
        self, split: str | None = None, include_failed: bool = False
    ) -> list[EpisodeRecord]:
        """Records sorted by id, of one split (or all); failed episodes only if asked."""
        if split is not None and split not in SPLITS:
            raise DataError(f"Unknown split {split!r}; expected one of {SPLITS}.")
        return [
            r
            for _, r in sorted(self.records.items())
            if (split is None or r.split == split) and (include_failed or r.success)
        ]

    def shard_path(self, record: EpisodeRecord) -> Path:
        return self.root / record.shard

    def problem(self, record: EpisodeRecord, deep: bool = False) -> str | None:
        """What is wrong with an episode's shard (None: fine). Size always; sha256 if deep."""
        try:
            if deep:
                verify_shard(
                    self.shard_path(record), record.sha256, size=record.size, length=record.length
                )
            else:
                path = self.shard_path(record)
                if not path.is_file():
                    return f"Shard {path} of episode {record.episode_id} does not exist."
                size = path.stat().st_size
                if size != record.size:
                    return (
                        f"Shard {path} of episode {record.episode_id} is {size} bytes, "
                        f"the manifest says {record.size} (truncated or rewritten)."
                    )
        except DataError as exc:
            return str(exc).replace(f" {RECOLLECT}", "")
        return None

    def missing(self, planned_ids: Iterable[str], deep: bool = False) -> list[str]:
        """The planned episode ids (in order) without a record or with a bad shard."""
        out = []
        for eid in planned_ids:
            record = self.records.get(eid)
            if record is None or self.problem(record, deep) is not None:
                out.append(eid)
        return out

    def verify(self, deep: bool = False) -> list[str]:
        """One line per broken shard (missing, wrong size; with ``deep`` also sha256/HDF5)."""
        problems = []
        for _, record in sorted(self.records.items()):
            problem = self.problem(record, deep)
            if problem is not None:
                problems.append(problem)
        return problems

    def summary(self) -> dict[str, Any]:
        """Counts for a collection report: episodes, successes, frames, per scenario/split."""
        per: dict[str, dict[str, Any]] = {}
        for _, r in sorted(self.records.items()):
            row = per.setdefault(
                r.scenario,
                {
                    "ability": r.ability,
                    "episodes": 0,
                    "success": 0,
                    "train": 0,
                    "val": 0,
                    "frames": 0,
                },
            )
            row["episodes"] += 1
            row["success"] += r.success
            row[r.split] += 1
            row["frames"] += r.length
        for row in per.values():
            row["success_rate"] = row["success"] / row["episodes"]
        return {
            "root": str(self.root),
            "episodes": len(self.records),
            "success": sum(r["success"] for r in per.values()),
            "frames": sum(r["frames"] for r in per.values()),
            "bytes": sum(r.size for r in self.records.values()),
            "per_scenario": per,
        }

    def describe(self) -> str:
        ok = sum(r.success for r in self.records.values())
        scenarios = sorted({r.scenario for r in self.records.values()})
        return (
            f"{len(self.records)} episodes ({ok} successful) of {len(scenarios)} scenarios "
            f"at {self.root}, image {self.image_size}, horizon {self.horizon}"
        )


def _pair(value: Any) -> tuple[int, int]:
    if isinstance(value, int):
        return (value, value)
    pair = tuple(int(v) for v in value)
    if len(pair) != 2:
        raise DataError(f"A size must be an int or [height, width], got {value!r}.")
    return pair  # type: ignore[return-value]


def _bool(value: Any, episode: str) -> bool:
    if isinstance(value, bool) or type(value).__name__ == "bool_":
        return bool(value)
    raise DataError(f"Episode {episode}: outcome.success must be a bool, got {value!r}.")


def _json_default(value: Any) -> Any:
    """json's hook for the numpy values in outcomes (so the manifest is plain JSON)."""
    plain = to_plain(value)
    if plain is not value:
        return plain
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


_PART = re.compile(r"^manifest-(\d+)-of-(\d+)\.json$")


def find_parts(root: Path | str) -> dict[ShardSpec, str]:
    """The part manifests of a sharded collection under ``root`` (spec -> name)."""
    parts: dict[ShardSpec, str] = {}
    for path in sorted((Path(root) / PARTS_DIR).glob("manifest-*-of-*.json")):
        match = _PART.match(path.name)
        if match:
            parts[ShardSpec(int(match[1]), int(match[2]))] = f"{PARTS_DIR}/{path.name}"
    return parts


def merge_parts(
    root: Path | str, planned_ids: Sequence[str], **fields: Any
) -> tuple[Manifest, list[str]]:
    """Merge the part manifests of a sharded collection into ``manifest.json``.

    Every planned episode must then have a verified shard (the part records over any the
    manifest already had); otherwise nothing is written and a DataError names the shards
    still to run. The merged part files are removed. Returns the manifest and the parts
    merged (none: the manifest was already complete).
    """
    root = Path(root)
    parts = find_parts(root)
    counts = sorted({spec.count for spec in parts})
    if len(counts) > 1:
        raise DataError(
            f"{root / PARTS_DIR} holds the parts of shardings into {counts} shards "
            f"({', '.join(parts.values())}): merge one sharding; move the stale parts aside."
        )
    manifest = Manifest.load_or_create(root, **fields)
    fresh = Manifest(root=root, **fields)
    for spec, name in parts.items():
        part = Manifest.load_or_create(root, name=name, **fields)
        if part.collection != fresh.collection:
            raise DataError(
                f"{part.path} (shard {spec}) was collected with {part.collection}, this "
                f"merge asks for {fresh.collection}: merge with the collection settings "
                f"the shards ran with."
            )
        for record in part.records.values():
            manifest.add(record)
    missing = manifest.missing(planned_ids, deep=True)
    if missing:
        position = {eid: i for i, eid in enumerate(planned_ids)}
        if not parts:
            raise DataError(
                f"Nothing to merge: {root / PARTS_DIR} holds no shard parts and "
                f"{manifest.path} lacks {len(missing)} of the {len(planned_ids)} planned "
                f"episodes (e.g. {missing[0]}). Run the shards first "
                f"(python -m drivelab.collect collect.shard=I/N, one per I), then merge."
            )
        count = counts[0]
        lacking: dict[int, int] = {}
        for eid in missing:
            owner = position[eid] % count
            lacking[owner] = lacking.get(owner, 0) + 1
        detail = "; ".join(
            f"shard {i}/{count}: {n} episode(s) missing"
            + ("" if ShardSpec(i, count) in parts else f" (no {part_name(ShardSpec(i, count))})")
            for i, n in sorted(lacking.items())
        )
        raise DataError(
            f"Cannot merge {root}: {detail}. Run (or finish) "
            + ", ".join(f"collect.shard={i}/{count}" for i in sorted(lacking))
            + " with the same arguments, then merge again; nothing was written."
        )
    manifest.save()
    for name in parts.values():
        (root / name).unlink(missing_ok=True)
    if (root / PARTS_DIR).is_dir() and not any((root / PARTS_DIR).iterdir()):
        (root / PARTS_DIR).rmdir()
    return manifest, list(parts.values())
