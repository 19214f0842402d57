"""Bad input (issue 25): every file a command reads gets one clear error whatever it holds,
a directory where a file is expected says so, every numeric config key has a declared
range (loss weights included), and a run dir, job folder or dataset has one owner.

Each command-line case checks exit status 2, one paragraph (no traceback) and that nothing
of the first owner's was touched.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
import typing
import zipfile
from pathlib import Path

import pytest
import torch

from drivelab.config import read_yaml
from drivelab.config.schema import CHECK_ONLY, SCHEMAS, _walk, range_rules
from drivelab.errors import (
    CompositionError,
    ConfigFileError,
    InputFileError,
    RunDirInUseError,
)
from drivelab.files import read_json_file
from drivelab.model import build_losses
from drivelab.runs import hold_dir, lock_paths
from drivelab.testing import OFFLINE
from drivelab.training.checkpoint import load_checkpoint

from conftest import REPO, run_cli

# --------------------------------------------------------------------------- checkpoints


def _ckpt_cases(d: Path) -> dict[str, tuple[Path, str]]:
    """name -> (a bad checkpoint, what its error must say)."""
    good = d / "good.ckpt"
    torch.save({"state_dict": {"w": torch.ones(64)}}, good)
    raw = good.read_bytes()
    cases = {
        "empty": (b"", "is empty (0 bytes)"),
        "truncated": (raw[: len(raw) // 2], "cannot be read safely"),
        "random": (os.urandom(4096), "cannot be read safely"),
    }
    out = {}
    for name, (data, words) in cases.items():
        (d / f"{name}.ckpt").write_bytes(data)
        out[name] = (d / f"{name}.ckpt", words)
    with zipfile.ZipFile(d / "zip.ckpt", "w") as z:  # a valid zip, no torch archive
        z.writestr("notes/readme.txt", "hello")
    out["zip"] = (d / "zip.ckpt", "a zip archive) cannot be read safely")
    torch.save([1, 2, 3], d / "list.ckpt")  # a torch file, not a checkpoint
    out["list"] = (d / "list.ckpt", "holds a list")
    torch.save({"epoch": 1}, d / "nostate.ckpt")
    out["nostate"] = (d / "nostate.ckpt", "holds no state_dict")
    (d / "dir.ckpt").mkdir()
    out["directory"] = (d / "dir.ckpt", "is a directory, not a file")
    out["missing"] = (d / "missing.ckpt", "does not exist")
    return out


CKPT_CASES = ["empty", "truncated", "random", "zip", "list", "nostate", "directory", "missing"]


@pytest.mark.parametrize("case", CKPT_CASES)
def test_every_bad_checkpoint_is_one_clear_error(tmp_path, case):
    path, words = _ckpt_cases(tmp_path)[case]
    with pytest.raises(InputFileError) as err:
        load_checkpoint(path)
    text = str(err.value)
    assert words in text and str(path) in text
    assert "\n" not in text and "pass the path of a .ckpt file" in text.lower()


def test_a_good_checkpoint_still_loads_weights_only(tmp_path, monkeypatch):
    torch.save({"state_dict": {"w": torch.ones(3)}}, tmp_path / "ok.ckpt")
    seen = {}
    real = torch.load

    def spy(*args, **kwargs):
        seen.update(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(torch, "load", spy)
    assert torch.equal(load_checkpoint(tmp_path / "ok.ckpt")["state_dict"]["w"], torch.ones(3))
    assert seen.get("weights_only") is True


def _one_paragraph(proc: subprocess.CompletedProcess, error: str) -> str:
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("drivelab: ")]
    assert len(lines) == 1 and f"drivelab: {error}: " in lines[0], proc.stderr[-3000:]
    return lines[0]


def test_a_zero_byte_last_ckpt_stops_a_resume_with_one_paragraph(tmp_path, run_here):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.ckpt").write_bytes(b"")
    proc = run_here(
        ["-m", "drivelab.train", "scale=smoke", "data=synthetic", "logger=csv",
         f"hydra.run.dir={run}"],
        cwd=tmp_path,
    )  # fmt: skip
    line = _one_paragraph(proc, "InputFileError")
    assert "last.ckpt is empty (0 bytes)" in line
    assert (run / "checkpoints" / "last.ckpt").read_bytes() == b""  # left for the user
    assert not (run / "metrics.json").exists()


def test_a_checkpoint_path_that_is_a_directory_says_so(tmp_path, run_here):
    (tmp_path / "ckptdir").mkdir()
    proc = run_here(
        ["-m", "drivelab.evaluate", "scale=smoke", "agent=checkpoint",
         f"ckpt={tmp_path / 'ckptdir'}", f"hydra.run.dir={tmp_path / 'eval'}"],
        cwd=tmp_path,
    )  # fmt: skip
    line = _one_paragraph(proc, "InputFileError")
    assert "ckptdir is a directory, not a file" in line and "does not exist" not in line


# --------------------------------------------------------------------------- JSON and YAML


@pytest.mark.parametrize(
    "content, words",
    [
        (b"", "is empty (0 bytes)"),
        (b'{"format": "drivelab-expert", "episodes": [', "is not valid JSON (line 1"),
        (b"\xff\xfe\x00garbage", "is not text"),
        (b"[1, 2]", "holds list JSON, not a JSON object"),
        (None, "is a directory, not a file"),
    ],
)
def test_every_bad_json_file_is_one_clear_error(tmp_path, content, words):
    path = tmp_path / "result.json"
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    with pytest.raises(InputFileError) as err:
        read_json_file(path, "The result file", "re-run the job that writes it.")
    assert words in str(err.value) and "re-run the job" in str(err.value)


@pytest.mark.parametrize("case", ["empty", "random", "truncated", "npy", "directory"])
def test_every_bad_npz_is_one_clear_error(tmp_path, case):
    import numpy as np

    from drivelab.files import read_npz

    path = tmp_path / "x.npz"
    np.savez(tmp_path / "good.npz", a=np.ones(500))
    raw = (tmp_path / "good.npz").read_bytes()
    if case == "directory":
        path.mkdir()
    elif case == "npy":
        np.save(tmp_path / "x.npy", np.ones(3))
        (tmp_path / "x.npy").rename(path)
    else:
        data = {"empty": b"", "random": os.urandom(300), "truncated": raw[: len(raw) // 2]}
        path.write_bytes(data[case])
    with pytest.raises(InputFileError) as err:
        read_npz(path, "The rater references", "Rebuild them.")
    assert str(path) in str(err.value) and "Rebuild them." in str(err.value)
    assert read_npz(tmp_path / "good.npz", "x", "y")["a"].shape == (500,)


def test_a_manifest_that_is_a_directory_or_truncated_says_so(tmp_path):
    from drivelab.data.manifest import Manifest

    (tmp_path / "a" / "manifest.json").mkdir(parents=True)
    with pytest.raises(InputFileError, match="manifest.json is a directory, not a file"):
        Manifest.load(tmp_path / "a")
    with pytest.raises(InputFileError, match="is a directory"):  # a collection would resume it
        Manifest.load_or_create(tmp_path / "a", image_size=64, bev_size=64, horizon=4)
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "manifest.json").write_text('{"format": "drivelab-ex')
    with pytest.raises(InputFileError, match="is not valid JSON"):
        Manifest.load(tmp_path / "b")


def test_a_shard_that_is_a_directory_says_so(tmp_path):
    from drivelab.data.shards import open_shard

    (tmp_path / "x.h5").mkdir()
    with pytest.raises(InputFileError, match="is a directory, not a file"):
        open_shard(tmp_path / "x.h5")
    (tmp_path / "y.h5").write_bytes(b"")
    with pytest.raises(InputFileError, match="is empty"):
        open_shard(tmp_path / "y.h5")


BROKEN_YAML = "report:\n  runs: outputs/x\n  tables: {val: {kind: ablation\n  out: [1, 2\n"


def test_read_yaml_names_file_and_line(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text(BROKEN_YAML)
    with pytest.raises(ConfigFileError) as err:
        read_yaml(path, "Study file")
    assert f"Study file {path} is not valid YAML, line 4" in str(err.value)
    (tmp_path / "d.yaml").mkdir()
    with pytest.raises(ConfigFileError, match="is a directory, not a file"):
        read_yaml(tmp_path / "d.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ConfigFileError, match="holds a YAML list"):
        read_yaml(tmp_path / "list.yaml")


def test_report_on_a_broken_study_file_is_one_paragraph(tmp_path, run_here):
    path = tmp_path / "broken.yaml"
    path.write_text(BROKEN_YAML)
    proc = run_here(["-m", "drivelab.report", str(path)], cwd=tmp_path)
    line = _one_paragraph(proc, "ConfigFileError")
    assert f"{path} is not valid YAML, line 4, column 6" in line


def test_a_config_name_with_a_yaml_error_is_one_paragraph(tmp_path, run_here):
    (tmp_path / "cfg").mkdir()
    (tmp_path / "cfg" / "broken.yaml").write_text(
        "defaults:\n  - train\n  - _self_\nseed: [1\nfoo: bar\n"
    )
    proc = run_here(
        ["-m", "drivelab.pipeline", "--config-dir", str(tmp_path / "cfg"),
         "--config-name", "broken", f"hydra.run.dir={tmp_path / 'run'}"],
        cwd=tmp_path,
    )  # fmt: skip
    line = _one_paragraph(proc, "ConfigFileError")
    assert f"{tmp_path / 'cfg' / 'broken.yaml'} is not valid YAML, line 5" in line
    assert not (tmp_path / "run").exists()


def test_a_vocabulary_with_a_broken_sidecar_is_one_clear_error(tmp_path):
    from drivelab_oxav.vocab import load_vocab

    vocab = tmp_path / "fps-k4.npz"
    vocab.write_bytes(b"not an npz")
    vocab.with_suffix(".json").write_text('{"sha256": ')
    with pytest.raises(InputFileError, match="is not valid JSON"):
        load_vocab(vocab)
    vocab.with_suffix(".json").unlink()
    vocab.with_suffix(".json").mkdir()
    with pytest.raises(InputFileError, match="is a directory, not a file"):
        load_vocab(vocab)


# --------------------------------------------------------------------------- ranges


@pytest.mark.parametrize("weight", [-1.0, float("nan"), float("inf"), "heavy", True])
def test_a_bad_loss_weight_is_refused_naming_the_key(weight):
    with pytest.raises(CompositionError) as err:
        build_losses(
            [{"name": "waypoint_l1", "weight": 1.0}, {"name": "waypoint_l1", "weight": weight}]
        )
    assert "model.losses[1].weight=" in str(err.value)
    with pytest.raises(CompositionError, match=r"model.losses.extra.weight="):
        build_losses(
            {"main": {"name": "waypoint_l1"}, "extra": {"name": "waypoint_l1", "weight": weight}}
        )


def test_a_zero_loss_weight_switches_it_off():
    assert build_losses([{"name": "waypoint_l1", "weight": 0}]).weights == [0.0]


def test_a_negative_loss_weight_stops_training_before_it_starts(tmp_path, run_here):
    run = tmp_path / "run"
    proc = run_here(
        ["-m", "drivelab.train", "scale=smoke", "data=synthetic", "logger=csv",
         "model.losses=[{name:waypoint_l1,weight:-1.0}]", f"hydra.run.dir={run}"],
        cwd=tmp_path,
    )  # fmt: skip
    line = _one_paragraph(proc, "CompositionError")
    assert "model.losses[0].weight=-1.0" in line
    assert not (run / "checkpoints").exists() and not (run / "metrics.json").exists()


def _numeric(hint: typing.Any) -> bool:
    """int or float, optional or a list of them."""
    args = [a for a in typing.get_args(hint) if a is not type(None)] or [hint]
    inner = []
    for a in args:
        inner += list(typing.get_args(a)) if typing.get_origin(a) is list else [a]
    return any(a in (int, float) for a in inner)


def test_every_numeric_schema_key_declares_a_range():
    """Walks every schema (the Hydra-typed ones and the check-only ones): an int, float or
    list-of-numbers key without ``metadata["range"]`` fails (add one in schema.py, with a
    comment where the choice is not obvious)."""
    missing = []
    mounts = [*CHECK_ONLY, *((mount, cls) for mount, cls, _ in SCHEMAS.values())]
    for mount, cls in mounts:
        for path, f in _walk(cls, mount):
            owner = next(
                c for c in _classes(cls) if f.name in {x.name for x in dataclasses.fields(c)}
            )
            hint = typing.get_type_hints(owner)[f.name]
            if _numeric(hint) and f.metadata.get("range") is None:
                missing.append(path)
    assert not missing, f"numeric keys without a declared range: {sorted(set(missing))}"
    # and the walk sees the keys this test is about
    assert {"controller.long_kp", "trainer.log_every_n_steps", "raters.lane_shifts"} <= {
        r.path for r in range_rules()
    }


def _classes(cls: type) -> list[type]:
    hints = typing.get_type_hints(cls)
    out = [cls]
    for f in dataclasses.fields(cls):
        for c in (f.metadata.get("keys"), hints[f.name], *typing.get_args(hints[f.name])):
            if isinstance(c, type) and dataclasses.is_dataclass(c) and c not in out:
                out += _classes(c)
    return out


def test_new_ranges_refuse_bad_values():
    from drivelab.config.schema import Each, Ints, Numbers

    assert not Numbers(0).ok(-0.25) and not Numbers(0).ok(math.nan)
    lanes = Each(Ints(-4, hi=4))
    assert lanes.ok([-1, 0, 1]) and not lanes.ok([0, 7]) and not lanes.ok(3)
    assert "each an integer in [-4, 4]" in lanes.want()
    pair = Each(Numbers(0, lo_open=True), size=2)
    assert pair.ok([0.5, 1.0]) and not pair.ok([0.5]) and not pair.ok([0.5, -1.0])


# --------------------------------------------------------------------------- one owner


HOLD = """
import sys, time
from pathlib import Path
from drivelab.runs import hold_dir
with hold_dir(Path(sys.argv[1]), name=sys.argv[2]):
    print("held", flush=True)
    time.sleep(float(sys.argv[3]))
"""


def _holder(directory: Path, name: str = "run", seconds: float = 120, env=None):
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(directory), name, str(seconds)],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, **OFFLINE, **(env or {})},
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
    return proc


def _snapshot(d: Path) -> dict[str, tuple[int, int]]:
    return {
        str(p.relative_to(d)): (p.stat().st_mtime_ns, p.stat().st_size)
        for p in sorted(d.rglob("*"))
        if p.is_file()
    }


def test_a_second_train_on_a_live_run_dir_refuses_naming_the_holder(tmp_path, run_here):
    run = tmp_path / "run"
    run.mkdir()
    (run / "status.json").write_text('{"status": "running"}')  # the first run's files
    holder = _holder(run)
    try:
        before = _snapshot(run)
        proc = run_here(
            ["-m", "drivelab.train", "scale=smoke", "data=synthetic", "seed=3",
             "trainer.max_epochs=8", f"hydra.run.dir={run}"],
            cwd=tmp_path,
        )  # fmt: skip
        line = _one_paragraph(proc, "RunDirInUseError")
        assert f"hydra.run.dir={run} is in use by pid {holder.pid} on " in line
        assert "started " in line and "`" in line  # the holder's command and start time
        assert _snapshot(run) == before  # no .hydra/, no log, no status.json of its own
        assert not (run / ".hydra").exists()
    finally:
        holder.kill()
        holder.wait()


def test_a_lock_left_by_a_killed_process_does_not_block(tmp_path):
    run = tmp_path / "run"
    holder = _holder(run)
    lock, record = lock_paths(run)
    assert json.loads(record.read_text())["pid"] == holder.pid
    with pytest.raises(RunDirInUseError, match=f"pid {holder.pid}"):
        with hold_dir(run):
            pass
    os.kill(holder.pid, signal.SIGKILL)
    holder.wait()
    assert lock.is_file() and record.is_file()  # what the killed run left behind
    started = time.monotonic()
    with hold_dir(run):  # the kernel released its flock: taken at once
        assert json.loads(record.read_text())["pid"] == os.getpid()
        with hold_dir(run):  # re-entrant in one process (the pipeline's training step)
            pass
    assert time.monotonic() - started < 5
    assert not record.exists()  # our record goes on release, the lock file stays
    assert lock.is_file()


def test_a_requeued_slurm_job_waits_for_its_earlier_process(tmp_path, monkeypatch):
    run = tmp_path / "run"
    env = {"SLURM_JOB_ID": "4242", "SLURM_PROCID": "0"}
    holder = _holder(run, seconds=2, env=env)
    try:
        monkeypatch.setenv("SLURM_JOB_ID", "4242")
        monkeypatch.setenv("SLURM_PROCID", "0")
        started = time.monotonic()
        with hold_dir(run):  # no refusal: the earlier process of this job is exiting
            assert time.monotonic() - started > 1.0  # it waited for that one to let go
            assert holder.wait(timeout=30) == 0
    finally:
        holder.kill()
        holder.wait()


def test_a_second_collector_into_one_dataset_refuses(tmp_path, run_here):
    root = tmp_path / "data"
    holder = _holder(root, name="manifest")
    try:
        proc = run_here(
            ["-m", "drivelab.collect", "scale=smoke", f"data.root={root}",
             "collect.scenarios=[cut_in]", "collect.episodes_per_scenario=1",
             f"hydra.run.dir={tmp_path / 'collect'}"],
            cwd=tmp_path,
        )  # fmt: skip
        line = _one_paragraph(proc, "RunDirInUseError")
        assert f"data.root={root} is in use by pid {holder.pid}" in line
        assert not (root / "manifest.json").exists() and not (root / "shards").exists()
    finally:
        holder.kill()
        holder.wait()


def test_a_relaunched_sweep_refuses_the_live_job_and_runs_the_others(tmp_path):
    sweep = tmp_path / "sweep"
    holder = _holder(sweep / "s1")
    try:
        proc = run_cli(
            ["-m", "drivelab.train", "-m", "scale=smoke", "data=synthetic", "logger=csv",
             "trainer.max_epochs=1", "seed=1,2", f"hydra.sweep.dir={sweep}",
             "hydra.sweep.subdir=s${seed}"],
            cwd=tmp_path,
            timeout=600,
        )  # fmt: skip
        assert proc.returncode == 2, proc.stderr[-3000:]
        assert "Traceback" not in proc.stderr
        out = proc.stdout + proc.stderr  # Hydra's job log: the console, stdout
        assert f"the job folder {sweep / 's1'} is in use by pid {holder.pid}" in out
        assert "a job of the multirun was refused" in proc.stderr
        assert not (sweep / "s1" / "status.json").exists()  # the live job's files untouched
        assert (sweep / "s2" / "metrics.json").is_file()  # the other job ran
    finally:
        holder.kill()
        holder.wait()


def test_the_lock_helper_lives_in_one_place():
    """Commands take their locks through drivelab.runs.hold_dir, not filelock directly."""
    users = [
        p.relative_to(REPO)
        for p in (REPO / "src" / "drivelab").rglob("*.py")
        if "filelock" in p.read_text()
    ]
    assert users == [Path("src/drivelab/runs.py")]


def test_report_study_path_that_is_a_directory_says_so(tmp_path):
    from drivelab.commands import report
    from drivelab.errors import ConfigFileError

    with pytest.raises(ConfigFileError, match="is a directory, not a file"):
        report.report(tmp_path, "small")


def test_report_skips_result_json_that_is_not_text_or_not_an_object(tmp_path):
    from drivelab.commands.reporting.jobs import load_results

    for name, data in (("a", b"\xff\xfe\x00garbage"), ("b", b"[1, 2]")):
        job = tmp_path / name
        job.mkdir()
        (job / "status.json").write_text('{"status": "succeeded"}')
        (job / "result.json").write_bytes(data)
    results, notes = load_results(tmp_path)
    assert results == []
    assert len(notes) == 2 and all("unreadable result.json" in n for n in notes)
