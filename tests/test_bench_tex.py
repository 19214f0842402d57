"""bench/tex.py (``python -m bench.tex``): the TEX-Drive speed benchmarks run end to end on a
reduced grid; the JSON has every section, every number is positive and finite, and the
derived figures (ratios, FPS, experts run) agree with the medians they come from. Speed
itself is never asserted."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest
import torch

from conftest import REPO

if str(REPO) not in sys.path:  # `bench` is a top-level folder of the checkout
    sys.path.insert(0, str(REPO))

from bench import tex  # noqa: E402

BATCH = 2  # the "large" batch of this reduced run (32 in the real one)
ROWS = ["none_single", "ktp_emoe"]


def leaves(tree, path=()):
    """(path, value) of every int/float leaf (bools, strings and None excluded)."""
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from leaves(v, (*path, str(k)))
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            yield from leaves(v, (*path, str(i)))
    elif isinstance(tree, (int, float)) and not isinstance(tree, bool):
        yield path, float(tree)


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_tex") / "tex.json"
    threads = torch.get_num_threads()
    returned = tex.main(
        [
            "--quick",
            "--only",
            "emoe",
            "temporal",
            "rows",
            "--rows",
            *ROWS,
            "--batch",
            str(BATCH),
            "--out",
            str(out),
        ]
    )
    assert torch.get_num_threads() == threads, "bench.tex must restore torch's thread count"
    written = json.loads(out.read_text())
    assert written == json.loads(json.dumps(returned, ensure_ascii=False))
    return written


def test_every_number_positive_and_finite(results):
    found = list(leaves(results))
    assert len(found) > 200
    for path, value in found:
        assert math.isfinite(value), path
        if any(p.startswith("slopes") for p in path):
            continue  # least-squares ms per unit: near 0 (either sign) where cost is flat
        assert value > 0, path


def test_emoe_grid_and_ratios(results):
    e = results["emoe"]
    assert e["d"] == 64 and e["context_tokens"] == 17  # scale small: width 64, 4x4 + 1 tokens
    by = {(c["N"], c["K3"], c["batch"]): c for c in e["configs"]}
    expected = {(n, 2) for n in tex.EXPERTS} | {(8, k) for k in tex.TOP_KS}
    assert set(by) == {(n, k, b) for n, k in expected for b in (1, BATCH)}
    for (n, k, b), c in by.items():
        assert c["repeats"] == 5
        if b == 1:  # sparse dispatch: exactly K3 decoders per closed-loop call, whatever N
            assert c["experts_run"] == k
        else:
            assert k <= c["experts_run"] <= min(n, b * k)
    r = e["ratios"]["batch_1"]["N16_over_N2_at_K3_2"]
    assert r["cpu"] == pytest.approx(by[(16, 2, 1)]["cpu_ms"] / by[(2, 2, 1)]["cpu_ms"])
    assert r["wall"] == pytest.approx(by[(16, 2, 1)]["wall_ms"] / by[(2, 2, 1)]["wall_ms"])
    r = e["ratios"][f"batch_{BATCH}"]["K3_8_over_K3_1_at_N8"]
    assert r["cpu"] == pytest.approx(by[(8, 8, BATCH)]["cpu_ms"] / by[(8, 1, BATCH)]["cpu_ms"])
    assert {s["batch"] for s in e["single_decoder"]} == {1, BATCH}


def test_temporal_grid_and_ratios(results):
    t = results["temporal"]
    assert t["K2"] == 3
    by = {(c["module"], c["K1"], c["batch"]): c for c in t["configs"]}
    assert set(by) == {
        (m, k1, b) for m in ("ktp", "tp") for k1 in tex.HISTORIES for b in (1, BATCH)
    }
    for b in (1, BATCH):
        r = t["ratios"][f"batch_{b}"]
        assert set(r["ktp_over_tp"]) == {str(k1) for k1 in tex.HISTORIES}
        assert r["ktp_over_tp"]["20"]["cpu"] == pytest.approx(
            by[("ktp", 20, b)]["cpu_ms"] / by[("tp", 20, b)]["cpu_ms"]
        )
        assert r["tp_K1_32_over_K1_4"]["wall"] == pytest.approx(
            by[("tp", 32, b)]["wall_ms"] / by[("tp", 4, b)]["wall_ms"]
        )


def test_rows(results):
    r = results["rows"]
    assert r["batch"] == BATCH and list(r["rows"]) == ROWS and r["ratios_over"] == ROWS[0]
    none, full = r["rows"]["none_single"], r["rows"]["ktp_emoe"]
    assert (none["temporal"], none["planner"]) == ("none", "single")
    assert (full["temporal"], full["planner"]) == ("ktp", "emoe")
    # the composed rows (tex_base: K1 = 20, history encoded without gradient)
    assert full["K1"] == 20 and full["history_grad"] is False
    assert none["frames_encoded_per_window"] == 1 and full["frames_encoded_per_window"] == 21
    assert none["experts_run_big_batch"] is None
    assert 2 <= full["experts_run_big_batch"] <= min(8, 2 * BATCH)  # K3 = 2, N = 8
    assert full["params"] > none["params"]
    for v in (none, full):
        assert v["fps_big"]["cpu"] == pytest.approx(1e3 * BATCH / v["window_big"]["cpu_ms"])
        assert v["fps_b1"]["wall"] == pytest.approx(1e3 / v["window_b1"]["wall_ms"])
        assert set(v["parts_b1"]) == {"encode", "temporal", "planner"}
        assert v["train_step_big"]["repeats"] == 2
    assert r["ratios"]["none_single"]["step_b1"] == {"cpu": 1.0, "wall": 1.0}
    assert r["ratios"]["ktp_emoe"]["train_step_big"]["cpu"] == pytest.approx(
        full["train_step_big"]["cpu_ms"] / none["train_step_big"]["cpu_ms"]
    )


def test_measure_round_robin_and_counts():
    calls: list[str] = []
    fns = {k: (lambda k=k: calls.append(k)) for k in "abc"}
    out = tex.measure(fns, repeats=4, warmup=1)
    # warm-up round, then rounds alternating forward and reversed order
    assert calls == list("abc") + list("abc") + list("cba") + list("abc") + list("cba")
    assert set(out) == set("abc")
    for t in out.values():
        assert t["repeats"] == 4 and t["cpu_ms"] >= 0 and t["wall_ms"] >= 0
    with pytest.raises(ValueError, match="repeats"):
        tex.measure(fns, repeats=0)


def test_unknown_row_is_rejected():
    with pytest.raises(ValueError, match="tex_table4"):
        tex.compose_row("ktp_rnn")
    with pytest.raises(SystemExit):
        tex.main(["--rows", "ktp_rnn", "--out", str(Path("/nonexistent/never.json"))])


@pytest.mark.slow  # > 10 s: the default suite stays under 10 min on 2 cores
def test_batching_section_compares_window_and_chunk_training_steps(tmp_path):
    """Both paths train for real on a generated TEST dataset (no dataset at --data)."""
    out = tmp_path / "tex.json"
    res = tex.main(
        ["--quick", "--only", "batching", "--data", str(tmp_path / "none"), "--out", str(out)]
    )["batching"]
    assert "generated" in res["data"]
    windows, chunks = res["paths"]["windows"], res["paths"]["chunks"]
    assert windows["frames_per_window"] == 21  # K1 + 1 frames per window
    # every frame once per batch: far below the window path's K1 + 1 per window, and the
    # larger the batch, the more of a chunk's history frames its windows share
    big = res["paths"]["chunks_256"]
    assert big["windows_per_batch"] > chunks["windows_per_batch"]
    assert big["frames_per_window"] < chunks["frames_per_window"]
    assert chunks["frames_per_window"] < windows["frames_per_window"] / 2
    assert windows["windows_per_batch"] == 32 and chunks["windows_per_batch"] > 16
    assert chunks["windows_per_epoch"] == windows["windows_per_epoch"]  # the same windows
    for p in (windows, chunks):
        assert p["steps"] == 2 and p["windows_per_s_cpu"] > 0 and p["peak_rss_mb"] > 0
        assert sum(p["cpu_share"].values()) == pytest.approx(1.0)
    assert res["speedup"]["chunks"]["cpu"] == pytest.approx(
        chunks["windows_per_s_cpu"] / windows["windows_per_s_cpu"]
    )


def test_the_hugepage_paths_differ_only_in_their_workers_environment(monkeypatch):
    """--hugepages: each path twice, its worker started with THP_MEM_ALLOC_ENABLE=1 (huge
    pages, drivelab.hugepages) and, as *_4k, with 0 (the allocators' defaults)."""
    import os
    import subprocess
    from unittest import mock

    from bench.batching import DEFAULT_PATHS, HUGEPAGE_ENVS, HUGEPAGE_PATHS

    assert HUGEPAGE_PATHS["windows_4k"] == HUGEPAGE_PATHS["windows"] == DEFAULT_PATHS["windows"]
    assert HUGEPAGE_PATHS["chunks_4k"] == HUGEPAGE_PATHS["chunks"] == DEFAULT_PATHS["chunks"]
    assert HUGEPAGE_ENVS == {
        n: {"THP_MEM_ALLOC_ENABLE": "0" if n.endswith("_4k") else "1"}
        for n in ("windows", "windows_4k", "chunks", "chunks_4k")
    }
    monkeypatch.setenv("THP_MEM_ALLOC_ENABLE", "1")
    monkeypatch.delenv("DRIVELAB_PROBE", raising=False)
    probe = "import os; print(os.environ['THP_MEM_ALLOC_ENABLE'], os.environ['DRIVELAB_PROBE'])"
    with mock.patch.dict(os.environ, {**HUGEPAGE_ENVS["chunks_4k"], "DRIVELAB_PROBE": "x"}):
        out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert out.stdout.split() == ["0", "x"]
    assert os.environ["THP_MEM_ALLOC_ENABLE"] == "1" and "DRIVELAB_PROBE" not in os.environ
