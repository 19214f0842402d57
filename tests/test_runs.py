"""drivelab.runs: the status.json lifecycle (run_status) and to_plain."""

from __future__ import annotations

import json

import numpy as np
import pytest
from omegaconf import OmegaConf

from drivelab.errors import CompositionError, DataError
from drivelab.runs import run_status, to_plain


def _status(run_dir):
    return json.loads((run_dir / "status.json").read_text())


def test_run_status_records_running_then_succeeded_with_the_hash(tmp_path):
    with run_status(tmp_path, "abc123") as status:
        status.running()
        assert _status(tmp_path) == {"status": "running", "config_hash": "abc123"}
    assert _status(tmp_path) == {"status": "succeeded", "config_hash": "abc123"}


def test_run_status_records_failed_with_the_error_and_reraises(tmp_path):
    with pytest.raises(ValueError, match="boom"), run_status(tmp_path, "abc123") as status:
        status.running()
        raise ValueError("boom")
    assert _status(tmp_path) == {
        "status": "failed",
        "error": "ValueError: boom",
        "error_type": "ValueError",
    }


def test_run_status_records_a_drivelab_error_as_its_paragraph(tmp_path):
    with pytest.raises(DataError), run_status(tmp_path):  # failed before it ran
        raise DataError("the dataset is missing")
    assert _status(tmp_path)["error"] == "the dataset is missing"
    assert _status(tmp_path)["error_type"] == "DataError"


def test_run_status_refuses_to_resume_another_configs_dir(tmp_path):
    with run_status(tmp_path, "aaa") as status:
        status.running()
    with pytest.raises(CompositionError, match="different config"):
        with run_status(tmp_path, "bbb") as status:
            status.running(resume=True)
    assert _status(tmp_path)["status"] == "failed"
    with run_status(tmp_path, "bbb") as status:  # resume=false starts over there
        status.running(resume=False)
    assert _status(tmp_path) == {"status": "succeeded", "config_hash": "bbb"}


def test_run_status_writes_nothing_where_it_does_not_write(tmp_path):
    with pytest.raises(RuntimeError), run_status(tmp_path, "abc", writes=False) as status:
        status.running()
        raise RuntimeError("not rank zero")
    assert not (tmp_path / "status.json").exists()


def test_to_plain_turns_config_nodes_and_numpy_values_into_python():
    node = OmegaConf.create({"a": {"b": [1, 2]}, "c": "${a.b}"})
    assert to_plain(node) == {"a": {"b": [1, 2]}, "c": [1, 2]}  # resolved
    assert type(to_plain(node)) is dict
    assert to_plain(OmegaConf.create([1, "x"])) == [1, "x"]
    assert to_plain(np.float32(0.5)) == 0.5 and type(to_plain(np.float32(0.5))) is float
    assert type(to_plain(np.int64(3))) is int
    assert to_plain(np.arange(3)) == [0, 1, 2]
    value = {"kept": (1, 2)}
    assert to_plain(value) is value  # anything else unchanged
