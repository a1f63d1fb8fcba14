"""Stacks that serve many trials: a trial in a reused stack runs exactly as in a fresh one, a trial whose
module was killed is retried once on a new stack, and the Ray executor gives the local executor's results."""

import os
import signal
import sys

import pytest

from stack.experiments.stackpool import LocalExecutor, TrialWorker
from stack.experiments.trial import TrialSpec
from stack.speedmap.model import SpeedModel

WORLD = "worlds/default.yaml"


def _spec(tmp, model, name, start, goal, seed, beta, timeout_s=4.0):
    return TrialSpec(
        world=WORLD,
        world_name="default",
        route=name,
        start=start,
        goal=goal,
        seed=seed,
        beta=beta,
        alpha=0.1,
        model=str(model),
        robot=name,
        out_dir=str(tmp),
        timeout_s=timeout_s,
    )


@pytest.fixture(scope="module")
def trials(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("stackpool")
    model = SpeedModel(["dirt", "vegetation"], seed=1).save(tmp / "model.pt")  # untrained: plumbing, not skill
    # x times out after 12 s; y reaches its goal after about 14 s. Stamps count on across a serving stack's
    # trials, so x after y runs 15 s later on the wire than x first: with float seconds of the absolute
    # stamps that changed x's last bits (up to 29fc647), enough to move a trajectory elsewhere.
    x = _spec(tmp, model, "x", (66.0, 8.0, 0.679), (92.0, 29.0), seed=3, beta=0.6, timeout_s=12.0)
    y = _spec(tmp, model, "y", (70.0, 12.0, 0.2), (95.0, 40.0), seed=5, beta=0.0, timeout_s=20.0)
    return tmp, x, y


@pytest.fixture(scope="module")
def local_runs(trials):
    """x first in a fresh stack, then y, then x again in the same (reused) stack, and x once more (the
    simulator's reset then keeps the scene of the same world and only makes the vehicle anew)."""
    tmp, x, y = trials
    worker = TrialWorker("sp", str(tmp / "launch"), wall_timeout_s=120.0)
    try:
        records = [worker.run(x), worker.run(y), worker.run(x), worker.run(x)]
        starts = worker.starts
        worker.on_started = None
    finally:
        worker.close()
    return records, starts


def test_a_trial_in_a_reused_stack_runs_as_in_a_fresh_one(local_runs):
    (first, other, again, same_world), starts = local_runs
    assert starts == 1  # one stack served all three
    for r in (first, other, again, same_world):
        assert r["ok"], r["error"]
        assert r["attempts"] == 1 and r["retried_because"] is None
    assert (first["stack_trial"], again["stack_trial"], same_world["stack_trial"]) == (1, 3, 4)
    assert first["ticks"] > 20 and first["messages"]["odom"] > 0 and first["wheel_commands"] > 0
    assert first["final_position"] != other["final_position"]  # different trials do differ
    # the same trial, fresh and fortieth alike: same pose (bit for bit), ticks and message counts
    for k in ("final_position", "ticks", "messages", "wheel_commands", "success", "time_s", "distance_m"):
        assert again[k] == first[k] == same_world[k], k
    assert other["success"] and not first["success"]  # y reaches its goal; x times out at 12 s


def test_a_trial_whose_module_was_killed_is_retried_on_a_new_stack(trials, local_runs):
    tmp, x, _ = trials
    (clean, *_), _ = local_runs
    worker = TrialWorker("rk", str(tmp / "launch-kill"), wall_timeout_s=120.0)
    killed = []

    def kill_speedmap(stack):
        pid = stack.pids()["speedmap"]
        os.kill(pid, signal.SIGKILL)  # a process of the stack this test launched
        killed.append(pid)

    worker.on_started = kill_speedmap
    try:
        record = worker.run(x)
    finally:
        worker.close()
    assert killed
    assert record["ok"], record["error"]
    assert record["attempts"] == 2 and "speedmap" in record["retried_because"]
    assert worker.starts == 2
    assert record["final_position"] == clean["final_position"] and record["messages"] == clean["messages"]


@pytest.mark.slow  # two more stacks
def test_the_local_executor_runs_trials_side_by_side(trials, local_runs):
    tmp, x, y = trials
    (first, other, *_), _ = local_runs
    executor = LocalExecutor(jobs=2, wall_timeout_s=120.0, robot_prefix="lx", log_dir=str(tmp / "launch-local"))
    records = {r["route"]: r for r in executor.run([x, y])}
    assert executor.stats()["stacks_started"] == 2
    for r, expected in ((records["x"], first), (records["y"], other)):
        assert r["final_position"] == expected["final_position"] and r["messages"] == expected["messages"]


def test_ray_is_not_imported_unless_chosen():
    import subprocess

    code = (
        "import sys, argparse; from stack.experiments import nav; "
        "p = argparse.ArgumentParser(); nav.add_arguments(p); a = p.parse_args([]); "
        "nav.make_executor(a, __import__('pathlib').Path('.')); print('ray' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "False", out.stderr


# In the default run (issue 17: CI runs the Ray test). Before ac1347c (the estimator dropped pre-start samples by
# arrival order) the Ray trial ended at another final position than the local one in 1 of 2 clean CI runs; after
# it, 3 consecutive runs passed at load 9-13 (one earlier run, while stack/experiments was being edited, failed).
def test_ray_executor_on_a_local_cluster_gives_the_local_results(trials, local_runs):
    from stack.experiments.ray_executor import RayExecutor  # the cluster extra: pip install -e '.[cluster]'

    tmp, x, y = trials
    (first, other, *_), _ = local_runs
    executor = RayExecutor(jobs=2, wall_timeout_s=120.0, log_dir=str(tmp / "launch-ray"))
    try:
        assert executor.cluster_nodes() == 1 and executor.stats()["actors"] == 2
        records = {r["route"]: r for r in executor.run([x, y])}
    finally:
        executor.close()
    assert set(records) == {"x", "y"}
    for r, expected in ((records["x"], first), (records["y"], other)):
        assert r["ok"], r["error"]
        for k in ("final_position", "ticks", "messages", "success", "time_s"):
            assert r[k] == expected[k], k


def test_tick_breakdown_splits_clock_to_ack_into_handler_waiting_and_transport():
    from stack.msgs import bushwhack_pb2 as bw
    from stack.runtime.lockstep import TickBreakdown

    b = TickBreakdown()
    ms = 1_000_000
    # clock out at 0; the node got it at 1 ms, its inputs were in at 4 ms, 2 ms of handlers, ack back at 8 ms
    b.add(
        "control",
        0,
        bw.TickAck(tick=1, clock_received_ns=1 * ms, ready_ns=4 * ms, handler_s=0.002, process_cpu_s=10.0),
        8 * ms,
    )
    b.add(
        "control",
        100 * ms,
        bw.TickAck(tick=2, clock_received_ns=101 * ms, ready_ns=101 * ms, handler_s=0.004, process_cpu_s=10.006),
        106 * ms,
    )
    row = b.per_tick_ms()["control"]
    # process CPU: from the first ack's reading to the last one's, over the ticks in between (6 ms / 1)
    assert row == pytest.approx(
        {"response_ms": 7.0, "waiting_ms": 1.5, "handler_ms": 3.0, "transport_ms": 2.5, "cpu_ms": 6.0}
    )


def test_throughput_counts_simulated_seconds_over_the_run_wall_time():
    from stack.experiments.nav import throughput_summary

    records = [
        {"ok": True, "success": True, "time_s": 12.0, "sim_s": 12.05, "overhead_s": 0.4},
        {"ok": True, "success": False, "time_s": 40.0, "sim_s": None},  # old path: the timeout
        {"ok": False, "success": False, "time_s": None, "error": "boom", "retried_because": "hung"},
    ]
    t = throughput_summary(records, wall_s=30.0, timeout_s=40.0, executor={"executor": "local", "jobs": 2})
    assert t["sim_s"] == pytest.approx(52.05)
    assert t["aggregate_rtf"] == pytest.approx(52.05 / 30.0)
    assert t["trials_per_minute"] == pytest.approx(6.0)
    assert (t["retried"], t["errors"], t["mean_overhead_s"]) == (1, 1, 0.4)


def test_trial_parameters_go_to_the_speed_map_and_launch_settings_pick_the_stack(tmp_path):
    from stack.experiments.stackpool import speedmap_request, stack_key

    fixed = _spec(tmp_path, "m.pt", "a", (0.0, 0.0, 0.0), (1.0, 1.0), seed=0, beta=0.3)
    assert speedmap_request(fixed) == {"model_path": "m.pt", "alpha": 0.1, "online_beta.enabled": False, "beta": 0.3}
    auto = _spec(tmp_path, "m.pt", "a", (0.0, 0.0, 0.0), (1.0, 1.0), seed=0, beta="auto")
    assert speedmap_request(auto, start_beta=0.5) == {
        "model_path": "m.pt",
        "alpha": 0.1,
        "online_beta.enabled": True,
        "beta": 0.5,
    }
    # β, seed, route differ per trial (services); the model and launch overrides need their own stack
    other = _spec(tmp_path, "m.pt", "b", (5.0, 0.0, 0.0), (9.0, 1.0), seed=4, beta=1.0)
    assert stack_key(fixed) == stack_key(other) == stack_key(auto)
    assert stack_key(fixed).launch_file == "nav_bench.yaml"
    from dataclasses import replace

    recorded = replace(fixed, record=str(tmp_path / "x.mcap"))
    assert stack_key(recorded).launch_file == "nav.yaml" and stack_key(recorded) != stack_key(fixed)


def test_recorded_trials_are_handed_out_last_and_the_rest_keep_their_order(tmp_path):
    # a recorded trial closes its stack after it: handed out early, it made a worker start its serving
    # stack again (a 56-trial sweep here started 5 stacks for 2 jobs)
    from dataclasses import replace

    from stack.experiments.stackpool import reuse_order

    specs = [
        _spec(tmp_path, "m.pt", f"r{i}", (0.0, 0.0, 0.0), (1.0, 1.0), seed=i, beta=b)
        for i, b in enumerate((0.0, 0.3, 0.6, 1.0))
    ]
    specs[0] = replace(specs[0], record=str(tmp_path / "example_beta0.mcap"))
    specs[2] = replace(specs[2], record=str(tmp_path / "example_beta0.6.mcap"))
    assert [s.route for s in reuse_order(specs)] == ["r1", "r3", "r0", "r2"]
    assert reuse_order(specs[1::2]) == specs[1::2]


def test_a_private_ray_whose_raylet_times_out_starting_is_started_again():
    # Ray's own 30 s raylet wait ran out at load 19 here; the condition cannot be produced on demand, so a
    # stand-in for the ray module plays it (the real Ray is the test above)
    from stack.experiments.ray_executor import RayExecutor

    class SlowRay:
        def __init__(self, failures: int, message: str = "The current node timed out during startup. ..."):
            self.failures, self.message, self.inits, self.shutdowns = failures, message, 0, 0

        def init(self, **kwargs):
            self.inits += 1
            assert kwargs["_node_ip_address"] == "127.0.0.1" and kwargs["include_dashboard"] is False
            if self.inits <= self.failures:
                raise Exception(self.message)

        def shutdown(self):
            self.shutdowns += 1

    executor = RayExecutor.__new__(RayExecutor)
    executor.jobs = 2
    executor.ray = SlowRay(failures=2)
    executor._start_private_ray()
    assert (executor.ray.inits, executor.ray.shutdowns) == (3, 2)
    executor.ray = SlowRay(failures=3)
    with pytest.raises(RuntimeError, match="timed out during startup"):
        executor._start_private_ray()
    executor.ray = SlowRay(failures=1, message="port 6379 in use")
    with pytest.raises(RuntimeError, match="port 6379 in use"):
        executor._start_private_ray()
    assert executor.ray.inits == 1  # anything else is not retried
