"""``drivelab.testing.run_cli``: a ``python -m`` command forked from the warm interpreter
gives what a fresh interpreter gives (exit status, stdout, stderr), and the cases that need a
fresh one get one."""

from __future__ import annotations

import subprocess
import textwrap
from pathlib import Path

import pytest

from drivelab.testing import run_cli

PROBE = textwrap.dedent(
    """
    import os, sys
    print("argv", sys.argv[1:], "cwd", os.getcwd(), "x", os.environ.get("PROBE_X"))
    print("to stderr", file=sys.stderr)
    what = sys.argv[1] if len(sys.argv) > 1 else "ok"
    if what == "exit3":
        sys.exit(3)
    if what == "message":
        sys.exit("a message exit")
    if what == "raise":
        raise ValueError("boom")
    if what == "sleep":
        import time
        time.sleep(30)
    if what == "start":  # the pools a command starts use the platform's default
        import multiprocessing
        print(multiprocessing.get_start_method())
    if what == "modules":
        print("torch" in sys.modules, "lightning" in sys.modules)
    """
)


@pytest.fixture
def probe(tmp_path: Path) -> Path:
    (tmp_path / "warm_probe_mod.py").write_text(PROBE)
    return tmp_path


@pytest.mark.parametrize("what", ["ok", "exit3", "message", "raise", "start"])
def test_warm_and_fresh_give_the_same_status_and_output(probe, what):
    warm = run_cli(["-m", "warm_probe_mod", what], cwd=probe, env={"PROBE_X": "1"})
    fresh = run_cli(["-m", "warm_probe_mod", what], cwd=probe, env={"PROBE_X": "1"}, fresh=True)
    assert warm.returncode == fresh.returncode == {"ok": 0, "exit3": 3, "start": 0}.get(what, 1)
    assert warm.stdout == fresh.stdout
    assert f"argv ['{what}'] cwd {probe} x 1" in warm.stdout
    if what == "raise":  # the traceback's frames differ (runpy's against the interpreter's)
        assert warm.stderr.splitlines()[-1] == fresh.stderr.splitlines()[-1] == "ValueError: boom"
    else:
        assert warm.stderr == fresh.stderr


def test_a_drivelab_refusal_is_the_same_warm_and_fresh(tmp_path):
    args = ["-m", "drivelab.train", "scale=smoke", "data=nope", f"hydra.run.dir={tmp_path}/r"]
    warm, fresh = run_cli(args, cwd=tmp_path), run_cli(args, cwd=tmp_path, fresh=True)
    assert warm.returncode == fresh.returncode == 2
    assert (warm.stdout, warm.stderr) == (fresh.stdout, fresh.stderr)
    assert "config group 'data' has no option 'nope'" in warm.stderr


def test_the_warm_child_starts_with_torch_imported_but_not_lightning(probe):
    out = run_cli(["-m", "warm_probe_mod", "modules"], cwd=probe).stdout
    assert out.splitlines()[-1] == "True False"  # Lightning's logger set-up is the command's


def test_a_command_past_its_timeout_is_killed(probe):
    with pytest.raises(subprocess.TimeoutExpired):
        run_cli(["-m", "warm_probe_mod", "sleep"], cwd=probe, timeout=2)


def test_a_new_pythonpath_gets_a_fresh_interpreter(probe, tmp_path_factory):
    elsewhere = tmp_path_factory.mktemp("elsewhere")
    (elsewhere / "warm_probe_other.py").write_text("print('found')\n")
    proc = run_cli(["-m", "warm_probe_other"], cwd=probe, env={"PYTHONPATH": str(elsewhere)})
    assert proc.returncode == 0 and proc.stdout == "found\n"
    out = run_cli(["-m", "warm_probe_mod", "modules"], cwd=probe, env={"PYTHONPATH": str(probe)})
    assert out.stdout.splitlines()[-1] == "False False"  # fresh: nothing imported before
