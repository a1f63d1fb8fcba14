"""The navigation benchmark: paired summary statistics, and a paired mini-sweep end to end."""

import json
import subprocess
import sys

import pytest

from sim.worldgen import generate_world, write_world
from stack.experiments.nav import complete_triples, summarise, table
from stack.experiments.stats import mcnemar_p, wilson_interval
from stack.speedmap.model import SpeedModel


def _trial(world, route, seed, beta, success, time_s=None, ok=True, t_ref=5.0, speed=None):
    return {
        "world": world,
        "route": route,
        "seed": seed,
        "beta": beta,
        "ok": ok,
        "success": success,
        "time_s": time_s if time_s is not None else (10.0 if success else 40.0),
        "average_speed": speed if speed is not None else (3.0 if success else 0.5),
        "reference_time_s": t_ref,
        "error": None if ok else "boom",
    }


def test_summary_is_paired_over_complete_triples():
    # β = 0 succeeds on triples 0-1, β = 0.5 on 0-5, β = 1 on 0-3; triple 7 has an error at β = 1 (dropped)
    results = []
    for i in range(8):
        results.append(_trial("w", f"r{i}", 0, 0.0, i < 2))
        results.append(_trial("w", f"r{i}", 0, 0.5, i < 6, time_s=20.0 if i < 6 else None))
        results.append(_trial("w", f"r{i}", 0, 1.0, i < 4, ok=i != 7))
    results.append(_trial("w", "extra", 0, 0.0, True))  # a triple without its other βs: not counted
    assert len(complete_triples(results, [0.0, 0.5, 1.0])) == 7
    rows = {r["beta"]: r for r in summarise(results, [0.0, 0.5, 1.0], timeout_s=40.0)}
    assert [rows[b]["trials"] for b in rows] == [7, 7, 7]
    assert [rows[b]["successes"] for b in rows] == [2, 6, 4]
    assert rows[1.0]["errors"] == 1
    assert rows[0.5]["best_beta"] == 0.5
    assert rows[0.5]["success_ci95"] == pytest.approx(list(wilson_interval(6, 7)))
    # vs β = 0: β = 0.5 alone succeeded on 4 triples, β = 0 alone on none
    assert rows[0.5]["discordant_vs_beta0"] == [4, 0]
    assert rows[0.5]["mcnemar_p_vs_beta0"] == pytest.approx(mcnemar_p(4, 0)) == pytest.approx(0.125)
    assert rows[0.0]["mcnemar_p_vs_beta0"] == 1.0
    assert rows[1.0]["discordant_vs_best"] == [0, 2] and rows[1.0]["mcnemar_p_vs_best"] == pytest.approx(0.5)
    # failures count at the timeout; SCT = t_ref / t for successes, 0 for failures
    assert rows[0.5]["mean_time_with_failures_s"] == pytest.approx((6 * 20.0 + 1 * 40.0) / 7)
    assert rows[0.5]["sct"] == pytest.approx(6 * (5.0 / 20.0) / 7)
    assert rows[0.0]["average_speed"] == pytest.approx(3.0)
    assert "| 0.5 (best, post hoc) | 6 / 7 | 86% (49%–97%) | 0.125 |" in table(list(rows.values()))


def test_cluster_interval_knows_the_worlds_and_best_is_post_hoc():
    # 4 worlds × 4 routes × 2 seeds: in w0 and w1 the setting succeeds where β = 0 fails, in w2 and w3 both
    # succeed, the setting 1 s faster. Paired intervals treat the 32 triples as independent; the worlds are not.
    results = []
    for w in range(4):
        for r in range(4):
            for seed in range(2):
                good = w < 2
                results.append(_trial(f"w{w}", f"r{r}", seed, 0.0, not good, time_s=20.0))
                results.append(_trial(f"w{w}", f"r{r}", seed, 0.5, True, time_s=10.0 if good else 19.0))
    rows = {r["beta"]: r for r in summarise(results, [0.0, 0.5], timeout_s=40.0)}
    row = rows[0.5]
    assert row["success_diff_vs_beta0"] == 0.5 and row["cluster"] == {"worlds": 4, "routes": 16, "resamples": 10000}
    paired, cluster = row["time_ratio_ci95"], row["time_ratio_cluster_ci95"]
    assert row["time_ratio_vs_beta0"] == pytest.approx((16 * 10 + 16 * 19) / (16 * 40 + 16 * 20))
    assert cluster[0] < paired[0] and cluster[1] > paired[1]  # wider: only 4 independent worlds
    # drawing 4 worlds of which k are good (k ~ Binomial(4, ½)): the difference is k/4; P(k = 0) = P(k = 4) = 1/16
    assert row["success_diff_cluster_ci95"] == [0.0, 1.0]
    assert rows[0.0]["success_diff_cluster_ci95"] == [0.0, 0.0] and rows[0.0]["time_ratio_cluster_ci95"] == [1.0, 1.0]
    assert all(r["best_is_post_hoc"] is True for r in rows.values())
    text = table(list(rows.values()))
    assert "p vs best (post hoc)" in text and "| 0.5 (best, post hoc) | 32 / 32 |" in text
    assert "cluster 95 % CI (worlds, routes): success − β=0's / time ratio" in text
    d, t = row["success_diff_cluster_ci95"], cluster
    assert f"| {d[0]:+.0%} to {d[1]:+.0%} / {t[0]:.3f}–{t[1]:.3f} |" in text and "| 0 / 1 |" in text
    # the paired permutation p is at its floor: every pair is faster (30 s or 1 s), none slower
    assert row["time_p_vs_beta0"] == row["time_p_floor"] == 1 / 10001
    assert "p ≤ 1/10001" in text and "p 0.0001" not in text


def test_git_commit_is_the_checkouts_head():
    from stack.experiments.nav import git_commit
    from stack.record.metadata import git_revision

    commit = git_commit()
    assert commit is not None and commit.split("+")[0] == git_revision()["git_revision"]
    assert len(commit.split("+")[0]) == 40


@pytest.fixture(scope="module")
def mini_sweep(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("nav")
    world = tmp / "w7.yaml"
    write_world(generate_world(7), world)
    model = SpeedModel(["dirt", "vegetation"], seed=1).save(tmp / "model.pt")  # untrained: plumbing, not skill
    out = tmp / "out"
    cmd = [
        sys.executable,
        "-m",
        "stack.cli",
        "experiment",
        "nav",
        "--world",
        str(world),
        "--quick",
        "--routes-per-world",
        "1",
        "--betas",
        "0",
        "1",
        "--timeout",
        "6",
        "--model",
        str(model),
        "--out",
        str(out),
        "--json",
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    return out, done


def test_paired_mini_sweep_end_to_end(mini_sweep):
    out, done = mini_sweep
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(done.stdout)
    assert report == json.loads((out / "results.json").read_text())
    assert report["complete"] and report["planned_trials"] == report["finished_trials"] == 2
    trials = report["trials"]
    triples = {(t["world"], t["route"], t["seed"]) for t in trials}
    assert len(triples) == 1
    for triple in triples:  # every β ran the same triple
        assert sorted(t["beta"] for t in trials if (t["world"], t["route"], t["seed"]) == triple) == [0.0, 1.0]
    for t in trials:
        assert t["ok"] and t["reference_time_s"] > 0
        assert t["success"] or t["time_s"] is None or t["time_s"] >= 6.0 - 0.1
    for row in report["summary"]:
        assert row["trials"] == 1
        for key in (
            "successes",
            "success_ci95",
            "mcnemar_p_vs_beta0",
            "mcnemar_p_vs_best",
            "mean_time_with_failures_s",
            "sct",
            "average_speed",
        ):
            assert key in row
        assert row["success_ci95"] == pytest.approx(list(wilson_interval(row["successes"], 1)))
        assert row["mean_time_with_failures_s"] <= 6.0 + 0.1
    assert (out / "nav_benchmark.png").stat().st_size > 0
    assert report["worlds"][0]["name"] == "w7" and report["worlds"][0]["routes"] == ["r0_veg_e25"]


def test_bad_world_file_is_a_one_line_error(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nsize: [10, 10]\n")
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "stack.cli",
            "experiment",
            "nav",
            "--world",
            str(bad),
            "--model",
            str(tmp_path / "none.pt"),
            "--out",
            str(tmp_path / "out"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and "bad.yaml" in done.stderr and "Traceback" not in done.stderr


def test_several_models_are_paired_per_model_and_pooled(tmp_path):
    from stack.experiments.nav import parse_models, per_model_summaries

    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    for m in (a, b):
        SpeedModel(["dirt", "vegetation"], seed=1).save(m)
    # model a: β 1 wins on both triples, β 0 on one; model b: β 0 wins on both, β 1 on none
    results = []
    for i in range(2):
        for model, wins in ((a, {0.0: i == 0, 1.0: True}), (b, {0.0: True, 1.0: False})):
            for beta, ok in wins.items():
                results.append({**_trial("w", f"r{i}", 0, beta, ok), "model": str(model.resolve())})
    per_model = per_model_summaries(results, [a.resolve(), b.resolve()], [0.0, 1.0], 40.0, None)
    rows_a = {r["beta"]: r for r in per_model[str(a.resolve())]}
    rows_b = {r["beta"]: r for r in per_model[str(b.resolve())]}
    assert [rows_a[0.0]["successes"], rows_a[1.0]["successes"]] == [1, 2]
    assert [rows_b[0.0]["successes"], rows_b[1.0]["successes"]] == [2, 0]
    # pooled: a (world, route, seed) triple run with two models is two paired units, not one
    assert len(complete_triples(results, [0.0, 1.0])) == 4
    pooled = {r["beta"]: r for r in summarise(results, [0.0, 1.0], 40.0)}
    assert pooled[0.0]["trials"] == 4 and pooled[0.0]["successes"] == 3 and pooled[1.0]["successes"] == 2
    assert parse_models(f"{a},{b}") == [a.resolve(), b.resolve()]
    for text, reason in ((str(a), "at least two"), (f"{a},{tmp_path / 'c.pt'}", "not found"), (f"{a},{a}", "repeat")):
        with pytest.raises(ValueError, match=reason):
            parse_models(text)
