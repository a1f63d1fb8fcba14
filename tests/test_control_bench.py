"""`bushwhack bench mppi` entry points: arguments, table and JSON output (timing figures are not asserted)."""

from __future__ import annotations

import argparse
import json

from stack.experiments import bench_mppi


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bench_mppi.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_bench_prints_json_for_each_size(capsys):
    code = bench_mppi.run(
        _args("--sizes", "64x10,32x5", "--repeats", "2", "--warmup", "1", "--no-reference", "--threads", "0", "--json")
    )
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert [(r["rollouts"], r["steps"]) for r in report["results"]] == [(64, 10), (32, 5)]
    assert all(r["ours_ms"] > 0 and r["ours_shipped_config_ms"] > 0 for r in report["results"])
    assert all(r["ours_new_map_ms"] > 0 for r in report["results"])


def test_bench_rejects_a_malformed_size(capsys):
    assert bench_mppi.run(_args("--sizes", "500by100", "--no-reference")) == 2
    assert "ROLLOUTSxSTEPS" in capsys.readouterr().out
