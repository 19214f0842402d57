"""The claims ledger (drivelab.commands.claims) and the statistics it rests on."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from drivelab import stats
from drivelab.commands import claims
from drivelab.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def test_holm_adjusts_step_down_in_input_order():
    # sorted 0.005, 0.01, 0.03, 0.04 -> x4, x3, x2, x1 = 0.02, 0.03, 0.06, 0.04 -> monotone
    adj = stats.holm([0.01, 0.04, 0.03, 0.005])
    assert adj == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert stats.holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])  # capped at 1
    nan_kept = stats.holm([0.01, math.nan])
    assert nan_kept[0] == pytest.approx(0.01) and math.isnan(nan_kept[1])


def test_t_test_from_interval_recovers_the_t_test_of_the_values():
    values = [4.0, 9.0, 1.5, 7.0, 3.0]
    mean, std, lo, hi = stats.mean_ci(values)
    test = stats.t_test_from_interval(mean, lo, hi, len(values))
    assert test["sd"] == pytest.approx(std)
    t = mean / (std / math.sqrt(len(values)))
    assert test["p"] == pytest.approx(2 * (1 - stats.t_cdf(t, len(values) - 1)))
    assert math.isnan(stats.t_test_from_interval(1.0, 0.0, 2.0, 1)["p"])


def test_seeds_for_power_matches_the_noncentral_t():
    # one-sample t, two-sided 0.05, 80% power: d = 1 needs 10, d = 0.5 needs 34 (Cohen)
    assert stats.seeds_for_power(1.0, 1.0, min_n=2) == 10
    assert stats.seeds_for_power(-0.5, 1.0, min_n=2) == 34
    assert stats.seeds_for_power(5.0, 1.0) == stats.MIN_SEEDS  # never below the floor
    assert stats.seeds_for_power(0.0, 1.0) is None


def test_seeds_for_power_has_the_power_it_claims():
    """Simulated studies of the returned size find the effect about 80% of the time."""
    rng = np.random.default_rng(0)
    n = stats.seeds_for_power(0.8, 1.0)
    q = stats.t_quantile(0.975, n - 1)
    x = rng.normal(0.8, 1.0, size=(4000, n))
    t = x.mean(axis=1) / (x.std(axis=1, ddof=1) / math.sqrt(n))
    assert 0.77 <= float((np.abs(t) > q).mean()) <= 0.86


def _table(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _claim(cid: str, contrast: str, a: float = 2.0, b: float = 1.0, **extra) -> dict:
    return {
        "id": cid,
        "claim": f"claim {cid}",
        "source": "Table 9",
        "metric": "ds",
        "paper": {"a": a, "b": b},
        "evidence": {"file": "study/c.csv", "row": {"contrast": contrast}, "machines": 2},
        "cost": {"jobs_per_seed": 2, "cpu_hours_per_job": 0.5},
        **extra,
    }


def _write_claims(path: Path, entries: list[dict]) -> Path:
    from omegaconf import OmegaConf

    path.write_text(OmegaConf.to_yaml({"paper": "A paper", "claims": entries}))
    return path


@pytest.fixture()
def results(tmp_path: Path) -> Path:
    (tmp_path / "study").mkdir()
    row = {"ds_diff_mean": 0, "ds_diff_seed_ci_low": 0, "ds_diff_seed_ci_high": 0}
    _table(
        tmp_path / "study" / "c.csv",
        [
            {
                "contrast": "clear win",
                **row,
                "ds_diff_mean": 5.0,
                "ds_diff_seed_ci_low": 3.0,
                "ds_diff_seed_ci_high": 7.0,
                "ds_diff_n_seeds": 6,
            },
            {
                "contrast": "clear loss",
                **row,
                "ds_diff_mean": -5.0,
                "ds_diff_seed_ci_low": -7.0,
                "ds_diff_seed_ci_high": -3.0,
                "ds_diff_n_seeds": 6,
            },
            {
                "contrast": "noise",
                **row,
                "ds_diff_mean": 0.5,
                "ds_diff_seed_ci_low": -4.0,
                "ds_diff_seed_ci_high": 5.0,
                "ds_diff_n_seeds": 6,
            },
            {
                "contrast": "three seeds",
                **row,
                "ds_diff_mean": 5.0,
                "ds_diff_seed_ci_low": 4.0,
                "ds_diff_seed_ci_high": 6.0,
                "ds_diff_n_seeds": 3,
            },
            {
                "contrast": "borderline",
                **row,
                "ds_diff_mean": 2.0,
                "ds_diff_seed_ci_low": 0.05,
                "ds_diff_seed_ci_high": 3.95,
                "ds_diff_n_seeds": 6,
            },
        ],
    )
    return tmp_path


def test_ledger_verdicts_holm_and_costs(tmp_path: Path, results: Path):
    path = _write_claims(
        tmp_path / "p.yaml",
        [
            _claim("win", "clear win"),
            _claim("loss", "clear loss"),
            {  # the same contrast, its seeds from two code revisions
                **_claim("flipped", "clear win", a=1.0, b=2.0),  # the paper says b > a
                "evidence": {
                    "file": "study/c.csv",
                    "row": {"contrast": "clear win"},
                    "machines": 1,
                    "revisions": 2,
                },
            },
            _claim("noise", "noise"),
            _claim("few", "three seeds"),
            _claim("border", "borderline"),  # p just under 0.05 alone, not after Holm
            {
                **_claim("never", "x"),
                "evidence": None,
                "why": "not run yet",
                "cost": {"jobs_per_seed": 2, "cpu_hours_per_job": 0.5, "sd": 1.0},
            },
        ],
    )
    rows = {r["id"]: r for r in claims.ledger([path], results)}
    assert rows["win"]["verdict"] == "reproduced"
    assert rows["loss"]["verdict"] == "refuted"
    assert rows["flipped"]["verdict"] == "refuted"
    assert rows["noise"]["verdict"] == "undecided"
    assert rows["few"]["verdict"] == "undecided" and "3 seeds" in rows["few"]["why"]
    assert rows["few"]["p"] < 0.05 and math.isnan(rows["few"]["p_holm"])  # not tested
    assert rows["border"]["p"] < 0.05 <= rows["border"]["p_holm"]
    assert rows["border"]["verdict"] == "undecided"
    assert rows["never"]["verdict"] == "not run"
    assert rows["win"]["machines"] == 2 and rows["win"]["n_seeds"] == 6
    assert rows["win"]["revisions"] == 1 and rows["never"]["revisions"] == ""
    assert rows["flipped"]["revisions"] == 2
    claims.write(list(rows.values()), tmp_path / "l.md", tmp_path / "l.csv")
    md = (tmp_path / "l.md").read_text()
    assert "| 1 (2 revisions) | **refuted** |" in md and "| 2 | **reproduced** |" in md
    # power at 0.05 / 7 for the paper's effect of 1 DS, at the measured per-seed spread
    noise = rows["noise"]
    assert noise["seeds_needed"] == stats.seeds_for_power(1.0, noise["sd"], alpha=0.05 / 7)
    extra = noise["seeds_needed"] - 6
    assert noise["cpu_hours_needed"] == pytest.approx(round(extra * 2 * 0.5, 2))
    assert rows["never"]["seeds_needed"] == stats.seeds_for_power(1.0, 1.0, alpha=0.05 / 7)
    ranked = sorted((r for r in rows.values() if r.get("rank")), key=lambda r: r["rank"])
    hours = [r["cpu_hours_needed"] for r in ranked]
    assert hours == sorted(hours) and {r["id"] for r in ranked} >= {"noise", "few"}


def test_ledger_refuses_bad_claims(tmp_path: Path, results: Path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("paper: x\nclaims: [\n")
    with pytest.raises(ConfigError, match="could not be read"):
        claims.ledger([bad], results)
    with pytest.raises(ConfigError, match="rows of .* match"):
        claims.ledger([_write_claims(tmp_path / "a.yaml", [_claim("a", "missing")])], results)
    twice = _write_claims(tmp_path / "b.yaml", [_claim("a", "noise"), _claim("a", "noise")])
    with pytest.raises(ConfigError, match="appears twice"):
        claims.ledger([twice], results)
    no_why = _write_claims(tmp_path / "c.yaml", [{**_claim("a", "noise"), "evidence": None}])
    with pytest.raises(ConfigError, match="needs `why:`"):
        claims.ledger([no_why], results)
    for value in (0, "two", 1.5):
        ev = {"file": "study/c.csv", "row": {"contrast": "noise"}, "revisions": value}
        bad_n = _write_claims(tmp_path / "d.yaml", [{**_claim("a", "noise"), "evidence": ev}])
        with pytest.raises(ConfigError, match="evidence.revisions.*at least 1"):
            claims.ledger([bad_n], results)


def test_unpaired_evidence_is_welch(tmp_path: Path):
    (tmp_path / "s").mkdir()
    _table(
        tmp_path / "s" / "t.csv",
        [
            {"m": "A", "x_mean": 10.0, "x_std": 1.0, "n_seeds": 6},
            {"m": "B", "x_mean": 8.0, "x_std": 2.0, "n_seeds": 5},
        ],
    )
    spec = {
        "id": "u",
        "metric": "x",
        "evidence": {"file": "s/t.csv", "kind": "unpaired", "a": {"m": "A"}, "b": {"m": "B"}},
    }
    est = claims.estimate(spec, tmp_path)
    se = math.sqrt(1 / 6 + 4 / 5)
    df = (1 / 6 + 4 / 5) ** 2 / ((1 / 6) ** 2 / 5 + (4 / 5) ** 2 / 4)
    assert est["estimate"] == pytest.approx(2.0)
    assert est["ci_high"] - 2.0 == pytest.approx(stats.t_quantile(0.975, df) * se)
    assert est["n_seeds"] == 5


def test_committed_ledger_is_current(tmp_path: Path):
    """docs/claims.md and docs/claims.csv are what `make claims` writes from the plugins'
    claims and the committed tables (regenerate: make claims)."""
    assert claims.main(["--out", str(tmp_path)]) == 0
    for name in ("claims.md", "claims.csv"):
        assert (tmp_path / name).read_text() == (ROOT / "docs" / name).read_text(), name


def test_every_paper_has_claims():
    papers = {claims._load(f)["paper"] for f in claims.claim_files()}
    assert papers >= {"TEX-Drive", "Open X-AV", "BYOL-Drive", "SAC + STF", "Think2Drive"}


def test_noise_split_reads_the_job_record(tmp_path: Path):
    """sigma_T^2 and sigma_E^2 of simulated paired jobs: per-seed effects spread 3.0,
    episodes 1.0 around them, 40 episodes a seed -> seed noise dominates."""
    from drivelab.commands.reporting.records import FORMAT, render

    rng = np.random.default_rng(1)
    jobs = []
    for seed in range(8):
        effect = 2.0 + rng.normal(0.0, 3.0)
        base = rng.normal(50.0, 5.0, size=40)  # shared by both sides: the pairing removes it
        for exp, shift in (("a", effect), ("b", 0.0)):
            episodes = [
                {
                    "scenario": "s",
                    "seed": k,
                    "driving_score": float(base[k] + shift + (rng.normal() if exp == "a" else 0.0)),
                    "success": True,
                    "route_completion": 1.0,
                    "crashed": False,
                }
                for k in range(40)
            ]
            jobs.append(
                {"job": f"{exp}/{seed}", "experiment": exp, "seed": seed, "episodes": episodes}
            )
    (tmp_path / "st").mkdir()
    head = {
        "format": FORMAT,
        "kind": "ablation",
        "notes": [],
        "references": {},
        "scale": "x",
        "sweep": "x.yaml",
        "table": "t",
    }
    (tmp_path / "st" / "t_jobs.json").write_text(render(head, jobs))
    spec = {
        "id": "n",
        "evidence": {
            "record": "st/t.csv",
            "jobs": {"a": {"experiment": "a"}, "b": {"experiment": "b"}},
        },
    }
    split = claims.noise_split(spec, tmp_path)
    assert split["m"] == 40
    assert split["sigma_e2"] == pytest.approx(1.0, rel=0.25)  # 312 df: sd ~0.08
    assert 2.0 < math.sqrt(split["sigma_t2"]) < 5.0
    missing = {"id": "n", "evidence": {**spec["evidence"], "record": "st/none.csv"}}
    with pytest.raises(ConfigError, match="no job record"):
        claims.noise_split(missing, tmp_path)
