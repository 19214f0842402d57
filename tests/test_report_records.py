"""Job records (issue 25, "every number traceable"): every table the report writes has a
``<file>_jobs.json`` of exactly what it was computed from, and the tables made again from the
records alone are the same files; the committed tables under docs/results are checked the
same way."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest

from drivelab.commands.report import report
from drivelab.commands.reporting import records
from drivelab.commands.reporting.records import find_records, read_records
from drivelab.testing import episode_summary

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs" / "results"
COMPANIONS = ("_contrasts", "_references")  # written beside a table, covered by its record

#: Committed tables that have no job record, and why. They were made before the report wrote
#: records, from runs that are gone; re-running a study's report writes its records: commit
#: them and remove the study's tables here. A table added without a record fails
#: test_committed_tables_without_records_are_the_documented_ones.
WITHOUT_RECORDS = {
    "byol_table4/table": "made before job records; runs gone",
    "oxav_table2/table": "made before job records; runs gone",
    "oxav_table3/table": "made before job records; runs gone",
    "oxav_table4/table": "made before job records; runs gone",
    "stf_sac/highway": "made before job records; runs gone",
    "stf_sac/intersection": "made before job records; runs gone",
    "stf_sac/obstacles_ac": "made before job records; runs gone (and pooled the setups)",
    "stf_sac/obstacles_acd": "made before job records; runs gone (and pooled the setups)",
    "stf_sac/obstacles_abcd": "made before job records; runs gone (and pooled the setups)",
    "tex_batching/table": "made before job records; runs gone",
    "tex_k2k3/k2": "made before job records; runs gone",
    "tex_k2k3/k3": "made before job records; runs gone",
    "tex_noise/table": "made before job records; runs gone",
    # a command's own output, not a study's report: python -m drivelab.robustness agent=expert
    # scale=small episodes=3 (docs/robustness.md), its robustness.json committed beside it
    "robustness/expert-small-3ep": "a drivelab.robustness run, no study jobs",
    # python -m drivelab.dagger experiment=tex_drive scale=small dagger.rounds=3
    # dagger.episodes_per_scenario=8 (docs/dagger.md): the run's own dagger.{csv,md,json,png}
    "dagger/small-tex_drive-seed0": "a drivelab.dagger run, no study jobs",
    # the 3-seed TEX-Drive study (code of d47de16 and before, another machine), kept beside
    # the 5-seed rerun that superseded it where it re-ran (tex_table4/, docs/results.md §3)
    "tex_table2_3seeds/table": "made before job records; runs gone",
    "tex_table3_3seeds/table": "made before job records; runs gone",
    "tex_table3_3seeds/variants": "made before job records; runs gone",
    "tex_table4_3seeds/table": "made before job records; runs gone",
    "think2drive/bricks": "made by drivelab_dreamer.figures bricks, not by the report",
    "think2drive/students": "made before job records; runs gone",
    "think2drive/table1": "made before job records; runs gone",
}


def _committed_tables() -> list[Path]:
    return sorted(p for p in DOCS.glob("*/*.csv") if not p.stem.endswith(COMPANIONS))


def _name(csv: Path) -> str:
    return f"{csv.parent.name}/{csv.stem}"


WITH_RECORDS = [p for p in _committed_tables() if find_records(p) is not None]


@pytest.mark.parametrize("csv", WITH_RECORDS, ids=[_name(p) for p in WITH_RECORDS])
def test_committed_table_regenerates_from_its_records(csv, tmp_path):
    rec = read_records(find_records(csv))
    study = ROOT / "sweeps" / rec["sweep"]
    written = report(study, rec["scale"], out=tmp_path, root=ROOT, from_records=DOCS)
    made = written[rec["table"]]
    assert made.read_text() == csv.read_text(), f"{_name(csv)}: CSV differs from its record"
    committed_md = csv.with_suffix(".md")
    if committed_md.is_file():
        assert made.with_suffix(".md").read_text() == committed_md.read_text()
    for suffix in COMPANIONS:
        committed = csv.with_name(f"{csv.stem}{suffix}.csv")
        if committed.is_file():
            assert made.with_name(committed.name).read_text() == committed.read_text()


def test_committed_tables_without_records_are_the_documented_ones():
    missing = {_name(p) for p in _committed_tables() if find_records(p) is None}
    assert missing - set(WITHOUT_RECORDS) == set(), (
        "committed tables without a job record (<file>_jobs.json): re-run the study's "
        "report and commit its records"
    )
    assert set(WITHOUT_RECORDS) - missing == set(), (
        "WITHOUT_RECORDS names tables that have a record now (or are gone): remove them"
    )


# ---------------------------------------------------------------- a synthetic study

STUDY = """
report:
  runs: outputs/sweeps/syn-{scale}
  command: make syn SCALE={scale}
  tables:
    main:
      kind: ablation
      title: "synthetic ablation"
      out: results/syn_main
      digits: 2
      label_columns: [method]
      reference: {experiment: syn/full}
      bootstrap: {resamples: 300, seed: 0}
      metrics:
        - {column: fde, path: openloop.overall.fde}
        - {column: ade_cm, path: val.val/ade, scale: 100}
        - {column: probe_r2, path: targets.x.r2, file: probe.json}
      contrast_metrics: [fde, probe_r2]
      rows:
        - {experiment: syn/full, method: full, label: full, paper: {ds: 70.0, fde: 1.5}}
        - {experiment: syn/base, method: base, label: base}
        - {experiment: syn/full, variant: n1, method: "full, N=1", label: "N=1"}
        - {experiment: syn/none, method: nothing ran, label: none}
      contrasts:
        - {label: "full − base", a: {experiment: syn/full}, b: {experiment: syn/base}}
        - {label: "full − N=1", a: {experiment: syn/full}, b: {experiment: syn/full, variant: n1}}
    setup:
      kind: ablation
      title: "synthetic, cut_in alone"
      out: results/syn_setup
      label_columns: [method]
      scenarios: [cut_in]
      reference: {experiment: syn/full}
      bootstrap: {resamples: 300, seed: 0}
      metrics:
        - {column: success, path: per_scenario.cut_in.success_rate, scale: 100.0}
      rows:
        - {experiment: syn/full, method: full}
        - {experiment: syn/base, method: base}
      contrasts:
        - {label: "full − base", a: {experiment: syn/full}, b: {experiment: syn/base}}
    openloop:
      kind: ablation
      closed_loop: false
      title: "synthetic open loop"
      out: results/syn_open
      label_columns: [post]
      metrics:
        - {column: fde, path: openloop.overall.fde}
      rows:
        - {select: {oxav.post: a}, post: a, paper: {fde: 2.0}}
        - {select: {oxav.post: b}, post: b}
      contrasts:
        - {label: "b − a", a: {select: {oxav.post: b}}, b: {select: {oxav.post: a}}}
    abilities:
      kind: abilities
      title: "synthetic abilities"
      out: results/syn_abilities
      label_columns: [method]
      rows:
        - experiment: syn/full
          method: full
          paper: {merging: 10.0, traffic_sign: 50.0, mean: 30.0}
        - {experiment: syn/base, method: base}
    spec:
      kind: specialization
      title: "synthetic specialisation"
      out: results/syn_spec
      label_columns: [method]
      rows:
        - {experiment: syn/full, method: full, paper: {routing_entropy: 0.5}}
        - {experiment: syn/base, method: base}
    k2:
      kind: curve
      title: "synthetic curve"
      out: results/syn_curve
      file: k2
      param: model.temporal.k2
      column: k2
      select: {experiment: syn/curve}
      baseline: {value: 3, select: {model.other: "1"}}
      reference: {value: 3}
      bootstrap: {resamples: 300, seed: 0}
  figure:
    out: results/syn_curve
    file: curves.png
    curves: {k2: "K2"}
"""
SCENARIOS = ("cut_in", "intersection")


def _summary(scenario: str, seed: int, ds: float, success: bool) -> dict:
    """An evaluator summary whose episode DS is ``ds`` (route completion ``ds`` / 100)."""
    ability = "emergency_brake" if scenario == "cut_in" else "give_way"
    return episode_summary(
        scenario=scenario, ability=ability, seed=seed, route_completion=ds / 100.0, success=success
    )


def _closed_loop(rng: np.random.Generator, level: float, n: int = 6) -> dict:
    """overall, per_scenario, per_ability and episodes of one evaluation around DS ``level``."""
    episodes = [
        {
            "scenario": SCENARIOS[i % 2],
            "seed": 100000 + i // 2,
            "driving_score": round(float(np.clip(level + rng.normal(0, 8), 0, 100)), 4),
            "success": bool(rng.random() < level / 100),
            "route_completion": 1.0,
            "crashed": bool(rng.random() < 0.2),
        }
        for i in range(2 * n)
    ]

    def table(eps: list[dict]) -> dict:
        return {
            "driving_score": float(np.mean([e["driving_score"] for e in eps])),
            "success_rate": float(np.mean([e["success"] for e in eps])),
            "crash_rate": float(np.mean([e["crashed"] for e in eps])),
            "episodes": len(eps),
            "avg_reward": float(rng.normal(10, 1)),
        }

    per_scenario = {s: table([e for e in episodes if e["scenario"] == s]) for s in SCENARIOS}
    overall = {**table(episodes), "multi_ability": float(rng.uniform(0.2, 0.8))}
    per_ability = {
        a: {"success_rate": float(rng.uniform(0, 1)), "episodes": n}
        for a in ("merging", "overtaking", "emergency_brake", "give_way", "traffic_sign")
    }
    return {
        "overall": overall,
        "per_scenario": per_scenario,
        "per_ability": per_ability,
        "episodes": episodes,
    }


def _write(runs: Path, name: str, result: dict, probe: dict | None = None) -> None:
    job = runs / name
    job.mkdir(parents=True)
    (job / "status.json").write_text(json.dumps({"status": "succeeded"}))
    (job / "result.json").write_text(json.dumps(result))
    if probe is not None:
        (job / "probe.json").write_text(json.dumps(probe))


def _synthetic_study(root: Path) -> Path:
    rng = np.random.default_rng(7)
    runs = root / "outputs/sweeps/syn-smoke"
    for exp, level in (("full", 70.0), ("base", 55.0)):
        for seed in range(6):
            result = {
                "experiment": f"syn/{exp}",
                "seed": seed,
                "overrides": {"experiment": f"syn/{exp}", "seed": str(seed), "unused": "x"},
                **_closed_loop(rng, level),
                "openloop": {"overall": {"fde": 1.0 + 0.1 * seed + rng.normal(0, 0.01)}},
                "val": {"val/ade": 0.5 + rng.normal(0, 0.05), "val/other": 1.0},
                "specialization": {
                    "routing_entropy": float(rng.uniform()),
                    "temporal_persistence": float(rng.uniform(1, 5)),
                    "utilization_entropy": float(rng.uniform()),
                    **({"top1_experts": 3.0} if seed % 2 else {}),  # older jobs lack it
                },
                "train": {"not_read": 1.0},
            }
            if exp == "full":
                result["variants"] = {
                    "n1": {
                        **_closed_loop(rng, 66.0),
                        "openloop": {"overall": {"fde": 1.2 + 0.1 * seed}},
                    },
                    "n5": {"overall": {"driving_score": 1.0}},  # no row reads it
                }
            probe = {"targets": {"x": {"r2": 0.6 + 0.01 * seed}, "y": {"r2": 0.1}}}
            _write(runs, f"syn/{exp}/seed_{seed}", result, probe if seed != 5 else None)
    for post, shift in (("a", 0.0), ("b", 0.3)):
        for seed in range(5):
            result = {
                "seed": seed,
                "overrides": {"oxav.post": post, "seed": str(seed)},
                "openloop": {"overall": {"fde": 2.0 + 0.2 * seed + shift}},
            }
            _write(runs, f"open/{post}/seed_{seed}", result)
    for k2, level in (("1", 50.0), ("5", 58.0)):
        for seed in range(2):
            result = {
                "experiment": "syn/curve",
                "seed": seed,
                "overrides": {"model.temporal.k2": k2, "seed": str(seed)},
                **_closed_loop(rng, level),
            }
            _write(runs, f"curve/k2_{k2}/seed_{seed}", result)
    for seed in range(2):  # the shared point, run by another sweep: counted at K2 = 3
        result = {
            "experiment": "syn/curve",
            "seed": seed,
            "overrides": {"model.other": "1", "seed": str(seed)},
            **_closed_loop(rng, 60.0),
        }
        _write(runs, f"curve/base/seed_{seed}", result)
    failed = runs / "syn/base/seed_9"
    failed.mkdir(parents=True)
    (failed / "status.json").write_text(json.dumps({"status": "failed", "error": "boom"}))
    ref = runs / "references" / "constant_velocity"
    ref.mkdir(parents=True)
    summaries = [
        _summary(SCENARIOS[i % 2], 100000 + i // 2, 40.0 + i, i % 3 == 0) for i in range(12)
    ]
    (ref / "eval.json").write_text(
        json.dumps(
            {
                "overall": {
                    "driving_score": 45.5,
                    "success_rate": 0.33,
                    "multi_ability": 0.3,
                    "crash_rate": 0.0,
                    "episodes": 12,
                },
                "per_scenario": {
                    s: {
                        "driving_score": 45.0,
                        "success_rate": 0.5,
                        "crash_rate": 0.0,
                        "episodes": 6,
                    }
                    for s in SCENARIOS
                },
                "episodes": summaries,
            }
        )
    )
    study = root / "sweeps" / "syn.yaml"
    study.parent.mkdir(parents=True)
    study.write_text(STUDY)
    return study


def _files(folder: Path) -> dict[str, str]:
    return {
        p.relative_to(folder).as_posix(): p.read_text()
        for p in sorted(folder.rglob("*"))
        if p.suffix in (".csv", ".md", ".json")
    }


def test_every_table_kind_regenerates_from_its_records_alone(tmp_path):
    study = _synthetic_study(tmp_path)
    written = report(study, "smoke", root=tmp_path)
    kinds = {"main", "setup", "openloop", "abilities", "spec", "k2"}
    assert {f"{k}_jobs" for k in kinds} <= set(written)
    first = _files(tmp_path / "results")
    assert len([f for f in first if f.endswith("_jobs.json")]) == len(kinds)
    # the runs are gone: only the records are left
    import shutil

    shutil.rmtree(tmp_path / "outputs")
    again = report(
        study, "small", root=tmp_path, from_records=tmp_path / "results", out=tmp_path / "regen"
    )
    assert {f"{k}_jobs" for k in kinds} <= set(again) and again["figure"].is_file()
    second = _files(tmp_path / "regen")
    assert second == first  # every CSV, Markdown and record, byte for byte


def test_records_hold_what_the_table_read_and_nothing_else(tmp_path):
    study = _synthetic_study(tmp_path)
    written = report(study, "smoke", root=tmp_path)
    text = written["main_jobs"].read_text()
    rec = json.loads(text)
    assert rec["format"] == records.FORMAT and rec["kind"] == "ablation"
    assert (rec["sweep"], rec["table"], rec["scale"]) == ("syn.yaml", "main", "smoke")
    assert any("boom" in n for n in rec["notes"])
    jobs = rec["jobs"]
    assert [j["job"] for j in jobs] == sorted(j["job"] for j in jobs)  # the folders' order
    assert {j["experiment"] for j in jobs} == {"syn/full", "syn/base"} and len(jobs) == 12
    full0 = next(j for j in jobs if j["job"] == "syn/full/seed_0")
    assert full0["seed"] == 0 and full0["overrides"] == {}  # selects on experiment only
    assert set(full0) == {
        "job", "experiment", "seed", "overrides", "overall", "episodes", "openloop", "val",
        "variants", "files",
    }  # fmt: skip
    assert set(full0["overall"]) == set(records.OVERALL)
    assert set(full0["episodes"][0]) == {
        "scenario", "seed", "driving_score", "success", "route_completion", "crashed",
    }  # fmt: skip
    assert full0["val"] == {"val/ade": pytest.approx(full0["val"]["val/ade"])}  # not val/other
    assert set(full0["variants"]) == {"n1"}  # the variant a row reads, not n5
    assert full0["files"] == {"probe.json": {"targets": {"x": {"r2": 0.6}}}}
    assert next(j for j in jobs if j["job"] == "syn/full/seed_5")["files"] == {"probe.json": None}
    assert "train" not in text and "per_ability" not in text and "specialization" not in text
    ref = rec["references"]["constant_velocity"]
    assert set(ref) == {"overall", "episodes"} and len(ref["episodes"]) == 12
    for line in text.splitlines()[1:]:  # one job a line, compact
        if line.startswith("  {"):
            assert json.loads(line.rstrip(",")) in jobs
    assert len(text.encode()) < 1_000_000
    floats = [e["driving_score"] for j in jobs for e in j["episodes"]]
    assert all(len(repr(f).split(".")[-1]) <= 10 for f in floats)
    setup = json.loads(written["setup_jobs"].read_text())
    assert set(setup["jobs"][0]["per_scenario"]) == {"cut_in"}  # the table's scenario only
    assert set(setup["references"]["constant_velocity"]["per_scenario"]) == {"cut_in"}
    curve = json.loads(written["k2_jobs"].read_text())
    assert len(curve["jobs"]) == 6  # K2 = 1, 5 and the baseline jobs
    assert {tuple(j["overrides"]) for j in curve["jobs"]} >= {("model.temporal.k2",)}
    abil = json.loads(written["abilities_jobs"].read_text())
    assert "per_ability" in abil["jobs"][0] and "episodes" not in abil["jobs"][0]
    assert abil["references"] == {}  # the abilities table shows no reference rows
    spec = json.loads(written["spec_jobs"].read_text())
    assert "specialization" in spec["jobs"][0]


def test_large_records_are_gzipped_and_read_back(tmp_path, monkeypatch):
    study = _synthetic_study(tmp_path)
    report(study, "smoke", root=tmp_path)
    plain = tmp_path / "results/syn_main/table_jobs.json"
    first = plain.read_bytes()
    monkeypatch.setattr(records, "MAX_PLAIN_BYTES", 100)
    written = report(study, "smoke", root=tmp_path)
    packed = written["main_jobs"]
    assert packed.name == "table_jobs.json.gz" and not plain.exists()
    assert gzip.decompress(packed.read_bytes()) == first
    assert packed.read_bytes() == report(study, "smoke", root=tmp_path)["main_jobs"].read_bytes()
    csv = (tmp_path / "results/syn_main/table.csv").read_text()
    again = report(
        study, "smoke", root=tmp_path, from_records=tmp_path / "results", out=tmp_path / "regen"
    )
    assert again["main"].read_text() == csv


def test_from_records_without_any_record_says_so(tmp_path):
    from drivelab.errors import DrivelabError

    study = _synthetic_study(tmp_path)
    with pytest.raises(DrivelabError, match="No job record of any table"):
        report(study, "smoke", root=tmp_path, from_records=tmp_path / "nothing")


def test_later_seeds_extend_a_recorded_table(tmp_path):
    """--with-records: the committed record plus a run folder of new seeds makes the table
    that all the runs together make; the merged record says what was added, regenerates
    byte for byte, and a job already recorded is refused."""
    import shutil

    from drivelab.errors import DrivelabError

    study = _synthetic_study(tmp_path)
    runs = tmp_path / "outputs/sweeps/syn-smoke"
    whole = report(study, "smoke", root=tmp_path, out=tmp_path / "whole")
    new = tmp_path / "later"
    for exp in ("full", "base"):
        for seed in (4, 5):
            (new / f"syn/{exp}").mkdir(parents=True, exist_ok=True)
            shutil.move(runs / f"syn/{exp}/seed_{seed}", new / f"syn/{exp}/seed_{seed}")
    first = report(study, "smoke", root=tmp_path, out=tmp_path / "first")
    assert first["main"].read_text() != whole["main"].read_text()  # seeds 4, 5 missing

    def extend(out: str, records: str = "first", scale: str = "smoke") -> dict:
        """The report of the new seeds with the records under ``records``, into ``out``."""
        return report(
            study, scale, runs=new, root=tmp_path, out=tmp_path / out,
            with_records=tmp_path / records,
        )  # fmt: skip

    merged = extend("merged")
    for table in ("main", "setup", "abilities", "spec", "k2"):
        assert merged[table].read_text() == whole[table].read_text(), table
    for companion in ("main_contrasts", "main_references"):
        assert merged[companion].read_text() == whole[companion].read_text()
    md = merged["main"].with_suffix(".md").read_text()
    assert f"Then 4 jobs added from `{new.as_posix()}` (`--with-records`)." in md
    assert md.replace(f"Then 4 jobs added from `{new.as_posix()}` (`--with-records`).\n\n", "") == (
        whole["main"].with_suffix(".md").read_text()
    )
    rec = json.loads(merged["main_jobs"].read_text())
    assert rec["added"] == [{"runs": new.as_posix(), "jobs": 4}]
    assert len(rec["jobs"]) == 12 and [j["job"] for j in rec["jobs"]] == sorted(
        j["job"] for j in rec["jobs"]
    )
    assert "added" not in json.loads(merged["k2_jobs"].read_text())  # it read none of them
    report(study, "smoke", root=tmp_path, from_records=tmp_path / "merged", out=tmp_path / "again")
    assert _files(tmp_path / "again") == _files(tmp_path / "merged")
    with pytest.raises(DrivelabError, match=r"4 job\(s\) under .* already in the record"):
        extend("twice", records="merged")
    with pytest.raises(DrivelabError, match="records scale=smoke"):
        extend("small", scale="small")
    (tmp_path / "first/syn_setup/table_jobs.json").unlink()  # a table without a record
    partial = extend("part")
    assert "setup" not in partial and partial["main"].read_text() == whole["main"].read_text()
    with pytest.raises(DrivelabError, match="No job record of any table"):
        extend("none", records="nothing")
    with pytest.raises(DrivelabError, match="pass one of the two"):
        report(study, "smoke", root=tmp_path, from_records=DOCS, with_records=DOCS)
