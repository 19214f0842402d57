"""Reading the files a command is given: one clear error per file kind, whatever the file
holds (missing, a directory, empty, truncated, random bytes, another kind of file).

Every reader raises a :class:`~drivelab.errors.DrivelabError` that names the file, says
what is wrong with it and what to do (``fix``), so a command exits 2 with one paragraph
(drivelab.config.cli) instead of a traceback of the parser that failed:

* :func:`expect_file`: the path is an existing regular file (a directory says so);
* :func:`read_json_file`: a JSON object (or list) from a file;
* :func:`read_npz`: the arrays of a ``.npz`` file (no pickles);
* :func:`read_yaml`: a YAML file as an OmegaConf node; a syntax error names file, line and
  column (:class:`~drivelab.errors.ConfigFileError`);
* :func:`yaml_error_message`: the same words for a YAML error raised elsewhere (Hydra
  composing a ``--config-name`` file).

Checkpoints (:func:`drivelab.training.checkpoint.load_checkpoint`), shards
(:func:`drivelab.data.shards.open_shard`) and vocabularies (drivelab-oxav) call
:func:`expect_file` first and word their own format's errors.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from omegaconf import DictConfig, OmegaConf

from drivelab.errors import ConfigFileError, InputFileError


def expect_file(path: str | Path, what: str, fix: str, error: type = InputFileError) -> Path:
    """``path`` as a Path if it is a regular file; else ``error`` saying it does not exist
    or is a directory (``what``: "Checkpoint", "The dataset manifest", ...; ``fix``: the
    sentence that says what to do)."""
    p = Path(path)
    if p.is_dir():
        raise error(f"{what} {p} is a directory, not a file: {fix}")
    if not p.exists():
        raise error(f"{what} {p} does not exist: {fix}")
    if not p.is_file():
        raise error(f"{what} {p} is not a regular file: {fix}")
    return p


def read_bytes(path: Path, what: str, fix: str) -> bytes:
    """The file's bytes (``expect_file`` first); an unreadable file says why."""
    p = expect_file(path, what, fix)
    try:
        return p.read_bytes()
    except OSError as exc:
        raise InputFileError(f"{what} {p} cannot be read ({exc.strerror or exc}): {fix}") from exc


def read_json_file(path: str | Path, what: str, fix: str, kind: type = dict) -> Any:
    """The JSON value of ``path``, which must be a ``kind`` (dict: an object; list; or
    ``object``: anything); every failure is an :class:`InputFileError` naming the file."""
    p = Path(path)
    raw = read_bytes(p, what, fix)
    if not raw.strip():
        raise InputFileError(f"{what} {p} is empty ({len(raw)} bytes): {fix}")
    try:
        data = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise InputFileError(
            f"{what} {p} is not text (byte {exc.start} is not UTF-8): not a JSON file. {fix}"
        ) from exc
    except json.JSONDecodeError as exc:
        raise InputFileError(
            f"{what} {p} is not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg}; "
            f"{len(raw)} bytes: truncated or edited?). {fix}"
        ) from exc
    if kind is not object and not isinstance(data, kind):
        want = {dict: "a JSON object ({...})", list: "a JSON list ([...])"}.get(kind, kind.__name__)
        raise InputFileError(
            f"{what} {p} holds {type(data).__name__} JSON, not {want}: not the file drivelab "
            f"wrote. {fix}"
        )
    return data


def read_npz(path: str | Path, what: str, fix: str) -> dict[str, np.ndarray]:
    """Every array of the ``.npz`` at ``path`` (``allow_pickle=False``); an empty, truncated
    or foreign file, or one holding pickled objects, is an :class:`InputFileError`."""
    p = expect_file(path, what, fix)
    size = p.stat().st_size
    if size == 0:
        raise InputFileError(f"{what} {p} is empty (0 bytes): {fix}")
    try:
        z = np.load(p, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise ValueError("a single .npy array, not an .npz archive")
        with z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        detail = str(exc).split(". ")[0] or type(exc).__name__
        raise InputFileError(
            f"{what} {p} ({size} bytes) is not a readable .npz archive ({detail}): "
            f"truncated, corrupt or another kind of file. {fix}"
        ) from exc


def yaml_error_message(exc: yaml.YAMLError, path: str | Path | None = None) -> str:
    """A YAML parser error in one sentence: file, line and column (1-based), the problem."""
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    name = str(path) if path is not None else getattr(mark, "name", None) or "a YAML file"
    where = f", line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    context, started = getattr(exc, "context", None), getattr(exc, "context_mark", None)
    if context and started is not None and started is not mark:
        context = f"{context} that starts at line {started.line + 1}"
    detail = f"{problem}{f' ({context})' if context else ''}"
    return (
        f"{name} is not valid YAML{where}: {detail}. Fix that line (a missing space after "
        f"':', a tab for indentation, an unclosed quote or bracket) and run the command again."
    )


def read_yaml(path: str | Path, what: str = "Config file") -> DictConfig:
    """``OmegaConf.load(path)`` with one :class:`ConfigFileError` for a missing file, a
    directory, bytes that are no text and a YAML syntax error (file, line, column)."""
    fix = "pass the path of a YAML file."
    p = expect_file(path, what, fix, error=ConfigFileError)
    try:
        text = p.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ConfigFileError(f"{what} {p} cannot be read ({exc.strerror or exc}).") from exc
    except UnicodeDecodeError as exc:
        raise ConfigFileError(
            f"{what} {p} is not text (byte {exc.start} is not UTF-8): {fix}"
        ) from exc
    try:
        node = OmegaConf.load(io.StringIO(text)) if text.strip() else OmegaConf.create({})
    except yaml.YAMLError as exc:
        raise ConfigFileError(f"{what} {yaml_error_message(exc, p)}") from exc
    except Exception as exc:  # noqa: BLE001 - OmegaConf refusing the parsed value
        raise ConfigFileError(
            f"{what} {p} is not a config ({str(exc).splitlines()[0]}): {fix}"
        ) from exc
    if not isinstance(node, DictConfig):
        raise ConfigFileError(
            f"{what} {p} holds a YAML list, not a mapping of keys (key: value): {fix}"
        )
    return node
