"""The Ray executor on a local 3-CPU cluster: the same numbers as the serial executor at any
worker count, and faults (a killed worker, a crashed worker, all workers gone, an exception
inside a rollout) handled without losing or changing anything."""

import os
import pickle
import re
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import ray

from meps_dist.core.envs import task_info
from meps_dist.config.resolve import resolve
from meps_dist.engine.executor import WorkerSpec
from meps_dist.engine.run import build_learner
from meps_dist.errors import RolloutError, WorkersLostError
from workers import dealing, ray_executor
from workers.ray_executor import RayExecutor

from tests.fault_envs import task as fault_task
from conftest import SMALL_TABLE, TOY, make_learner, strip_wall_clock, train_rows

CLUSTER_CPUS = 3


@pytest.fixture(scope="module", autouse=True)
def local_cluster(tmp_path_factory):
    marker = tmp_path_factory.mktemp("crash") / "crashed-once"
    os.environ["MEPS_DIST_CRASH_MARKER"] = str(marker)  # inherited by the workers (CrashOnce-v0)
    # the workers import tests.fault_envs for its tasks, from the repository root, wherever pytest runs
    pythonpath = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(Path(__file__).resolve().parent.parent), pythonpath]))
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    ray.init(num_cpus=CLUSTER_CPUS, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield marker
    ray.shutdown()
    os.environ.pop("MEPS_DIST_CRASH_MARKER", None)
    if pythonpath is None:
        os.environ.pop("PYTHONPATH", None)
    else:
        os.environ["PYTHONPATH"] = pythonpath


def ray_learner(algo, workers, env_id=TOY, overrides=(), worker_timeout_s=60.0, log=None, **run_fields):
    """A Learner on the Ray executor, built as every run is (engine/run.py)."""
    overrides = [f"noise_table_size={SMALL_TABLE}", f"worker_timeout_s={worker_timeout_s}", *overrides]
    run, algo_config = resolve(algo, env_id, None, overrides, executor="ray", workers=workers, **run_fields)
    task = task_info(run.env_id, run.max_episode_steps, run.env_kwargs)
    return build_learner(run, algo_config, task, say=log or (lambda *_: None))


@pytest.mark.parametrize(
    "algo, overrides",
    [("meps", ["N=6", "b=3", "M=2"]), ("ars", ["N=5", "b=2"]), ("ves", ["N=5", "M=2"]), ("cmaes", ["population=7"])],
)
def test_ray_gives_the_serial_numbers_at_1_2_and_3_workers(algo, overrides):
    serial = make_learner(algo, overrides=overrides, iterations=3)
    reference = strip_wall_clock(train_rows(serial))
    for workers in (1, 2, 3):
        learner = ray_learner(algo, workers, overrides=overrides, iterations=3)
        rows = train_rows(learner)
        assert np.array_equal(learner.strategy.mean, serial.strategy.mean), workers
        assert strip_wall_clock(rows) == reference, workers


@pytest.mark.parametrize("settings", [[], ["dealing=static"], ["score_on=scorer"]])
def test_a_context_put_in_the_object_store_gives_the_numbers_of_one_sent_inline(monkeypatch, settings):
    # a small context travels inline with each chunk, a large one is put once (INLINE_CONTEXT_BYTES)
    overrides = ["N=5", "b=2", *settings]
    puts = []
    put = ray_executor.ray.put
    monkeypatch.setattr(
        ray_executor.ray, "put", lambda value, **kw: puts.append(type(value).__name__) or put(value, **kw)
    )
    inline = ray_learner("ars", 2, overrides=overrides, iterations=3)
    inline_rows = train_rows(inline)
    assert "RolloutContext" not in puts
    size = len(pickle.dumps(inline.context(inline.strategy.rollout_needs()), protocol=pickle.HIGHEST_PROTOCOL))
    monkeypatch.setattr(ray_executor, "INLINE_CONTEXT_BYTES", size - 1)
    large = ray_learner("ars", 2, overrides=overrides, iterations=3)
    large_rows = train_rows(large)
    assert puts.count("RolloutContext") == 3  # one an iteration
    assert strip_wall_clock(large_rows) == strip_wall_clock(inline_rows)
    assert np.array_equal(large.strategy.mean, inline.strategy.mean)
    if not settings:  # 10 training episodes and the evaluation go out as two chunks: inline, two copies
        assert [i["bytes_sent"] - p["bytes_sent"] for i, p in zip(inline_rows, large_rows)] == [size] * 3


@pytest.mark.parametrize("baseline, draws, workers", [("none", 1, (2,)), ("iteration_mean", 2, (1, 2))])
def test_ray_gives_the_serial_numbers_on_mujoco(baseline, draws, workers):
    # Hopper's episodes end unequally, so the length-neutral bonus's h_bar is a real average
    overrides = ["N=3", "b=2", f"M={draws}", f"entropy_baseline={baseline}", "env.healthy_reward=1.5"]
    serial = make_learner("meps", "Hopper-v5", overrides, iterations=2)
    reference = strip_wall_clock(train_rows(serial))
    for count in workers:
        learner = ray_learner("meps", count, "Hopper-v5", overrides, iterations=2)
        assert strip_wall_clock(train_rows(learner)) == reference, count
        assert np.array_equal(learner.strategy.mean, serial.strategy.mean), count


def test_the_evaluation_episodes_run_on_the_scorer_and_give_the_numbers_of_the_workers():
    overrides = ["N=4", "b=2"]
    on_workers = ray_learner("ars", 2, "Hopper-v5", [*overrides, "score_on=workers"], iterations=3)
    reference = strip_wall_clock(train_rows(on_workers))
    assert on_workers.executor.jobs_scored == 0
    learner = ray_learner("ars", 2, "Hopper-v5", [*overrides, "score_on=scorer"], iterations=3, log=(said := []).append)
    rows = [learner.step()]
    assert learner.executor.jobs_scored == 1  # one evaluation episode an iteration, 8 training ones on the workers
    ray.kill(learner.executor.scorer.handle, no_restart=True)  # as a task that crashes its process would
    rows += train_rows(learner)
    assert any(line.startswith("meps-dist: scorer (") and " lost (" in line for line in said), said
    assert learner.executor.jobs_scored == 2  # the lost one's episode ran on the workers; a new scorer took the third
    assert strip_wall_clock(rows) == reference
    # more evaluation episodes than a worker's share of the call (ceil(14 / 3) = 5) go to the workers
    many = ray_learner("ars", 2, "Hopper-v5", ["N=2", "b=2", "eval_episodes=10", "score_on=scorer"], iterations=1)
    many_rows = train_rows(many)
    assert many.executor.jobs_scored == 0 and many_rows[0]["eval_return"] is not None


def test_a_worker_killed_mid_iteration_changes_nothing():
    overrides = ["N=6", "b=3", "M=1"]
    serial = make_learner("meps", "Swimmer-v5", overrides, iterations=3)
    reference = strip_wall_clock(train_rows(serial))

    said = []
    learner = ray_learner("meps", 2, "Swimmer-v5", overrides, iterations=3, log=said.append)
    victim = learner.executor.worker_info()[0]["pid"]
    killed = []

    def on_metrics(row):
        if row["iteration"] == 1:  # kill a worker while iteration 2's rollouts run
            threading.Timer(0.3, lambda: (os.kill(victim, signal.SIGKILL), killed.append(victim))).start()

    rows = []
    learner.train(lambda row: (rows.append(row), on_metrics(row)))
    assert killed == [victim]
    assert learner.executor.workers_replaced >= 1
    assert any(f"pid {victim}) lost" in line for line in said), said  # noticed as lost, its jobs run again
    assert strip_wall_clock(rows) == reference
    assert np.array_equal(learner.strategy.mean, serial.strategy.mean)
    learner.executor.close()


def test_a_worker_whose_process_crashes_is_replaced(local_cluster):
    assert not local_cluster.exists()
    serial = make_learner("ars", overrides=["N=4", "b=2"], iterations=2)
    reference = strip_wall_clock(train_rows(serial))
    learner = ray_learner("ars", 2, fault_task("CrashOnce"), ["N=4", "b=2"], iterations=2)
    assert strip_wall_clock(train_rows(learner)) == reference  # CrashOnce is LinearTarget once it has crashed
    assert local_cluster.exists(), "no worker crashed"
    assert learner.executor.workers_replaced >= 1


def test_a_job_that_kills_every_worker_is_named_and_not_the_jobs_beside_it():
    learner = ray_learner("ars", 2, fault_task("CrashOnSeed"), ["N=4", "b=2"], iterations=1)
    with pytest.raises(RolloutError) as info:
        learner.step()
    message = str(info.value)
    assert "died 3 times" in message, message
    seed = int(re.search(r"env seed (\d+)", message).group(1))
    assert seed % 4 == 0, message  # the poisoned job; its chunk's healthy jobs ran alone and passed
    assert learner.counters.iteration == 0
    learner.executor.close()


def test_all_workers_gone_stops_with_a_clear_error_and_nothing_half_applied():
    learner = ray_learner("ars", 2, overrides=["N=4", "b=2"], iterations=5, worker_timeout_s=4.0)
    learner.step()
    mu_after_one = learner.strategy.mean.copy()

    @ray.remote(num_cpus=CLUSTER_CPUS)
    class Hog:
        def ping(self):
            return True

    for slot in learner.executor.pool.slots:
        ray.kill(slot.handle, no_restart=True)
    hog = Hog.remote()  # takes every CPU, so no replacement worker can start
    ray.get(hog.ping.remote(), timeout=60)
    start = time.monotonic()
    with pytest.raises(WorkersLostError, match="no Ray worker answered for 4 s"):
        learner.step()
    assert time.monotonic() - start < 30
    assert learner.counters.iteration == 1
    assert np.array_equal(learner.strategy.mean, mu_after_one)
    ray.kill(hog)
    learner.executor.close()


@pytest.mark.parametrize("executor", ["serial", "ray"])
def test_an_exception_inside_a_rollout_names_the_job_the_worker_and_the_traceback(executor):
    if executor == "serial":
        learner = make_learner("ars", fault_task("RaiseInStep"), ["N=2", "b=1"], iterations=1)
    else:
        learner = ray_learner("ars", 2, fault_task("RaiseInStep"), ["N=2", "b=1"], iterations=1)
    with pytest.raises(RolloutError) as info:
        learner.step()
    message = str(info.value)
    assert re.search(r"iteration 1: job \d+ failed on (worker \d+ \(.*, pid \d+\)|the serial executor): ", message)
    assert "FloatingPointError: simulated physics blow-up at step 5" in message
    assert "original traceback" in message and "fault_envs.py" in message
    learner.executor.close()


def test_more_workers_than_cpus_uses_what_there_is():
    said = []
    executor = RayExecutor(WorkerSpec(TOY, 0, SMALL_TABLE), workers=5, log=said.append)
    assert executor.workers == CLUSTER_CPUS and len(executor.worker_info()) == CLUSTER_CPUS
    assert all("127.0.0.1, pid" in w["name"] for w in executor.worker_info())  # a local cluster stays on loopback
    from meps_dist.core.machine import cpu_info

    assert {w["cpu"]["blas"] for w in executor.worker_info()} == {cpu_info()["blas"]}  # one BLAS kernel (_blas.py)
    assert said and "more than the cluster's 3 CPUs; using 3 workers now, the other 2 when nodes" in said[0]
    executor.close()


def test_a_slow_worker_is_waited_for_not_taken_for_lost():
    """A chunk that takes longer than worker_timeout_s (a loaded machine, long episodes) on a
    worker that is alive: the executor asks the worker, says so, and waits; the iteration
    completes with the serial numbers (runs used to fail here with 'no Ray worker answered')."""
    overrides = ["N=1", "b=1", "max_episode_steps=6"]
    said = []
    learner = ray_learner(
        "ars",
        1,
        env_id="meps_dist/FixedCost-v0",
        overrides=[*overrides, "env.step_s=0.2"],
        iterations=1,
        worker_timeout_s=0.8,
        log=said.append,
    )
    row = learner.step()  # 3 episodes of 1.2 s on one worker: 3.6 s without an answer
    learner.executor.close()
    assert any("are alive; waiting on" in line for line in said), said
    # FixedCost's numbers do not depend on how long a step sleeps: the serial reference need not sleep
    serial = make_learner("ars", env_id="meps_dist/FixedCost-v0", overrides=[*overrides, "env.step_s=0"], iterations=1)
    assert row["train_return_mean"] == serial.step()["train_return_mean"]


# Hopper from a random policy with long episodes allowed (some fall early, some last 300 steps)
STEAL_OVERRIDES = [
    "N=8",
    "b=4",
    "M=2",
    "entropy_baseline=iteration_mean",
    "dealing=steal",
    "max_episode_steps=300",
    "env.healthy_angle_range=[-1.0,1.0]",
    "env.healthy_z_range=[0.3,3.0]",
]


def test_stealing_running_episodes_gives_the_serial_numbers_at_1_2_and_3_workers(monkeypatch):
    """dealing = "steal": a worker that has finished its chunk takes half of a running chunk's
    episodes, MuJoCo state and all, and goes on with them: the rows and mu of the serial executor
    at every worker count, and episodes were given at 2 and 3 workers.
    NOTE: whether a call gives depends on timing (a chunk that ends with the thief's, both at
    the time limit, gives nothing): one call in ten or so gives nothing at 2 workers, and once all
    three calls of a 3-iteration run did; so the gives are counted over 5 iterations at 2 and 3 workers"""
    monkeypatch.setattr(dealing, "STEAL_AFTER_S", 0.0)  # (these calls are shorter than it)
    serial = make_learner("meps", "Hopper-v5", STEAL_OVERRIDES, iterations=5)
    reference = strip_wall_clock(train_rows(serial))
    given = {}
    for count in (1, 2, 3):
        learner = ray_learner("meps", count, "Hopper-v5", STEAL_OVERRIDES, iterations=5)
        assert strip_wall_clock(train_rows(learner)) == reference, count
        assert np.array_equal(learner.strategy.mean, serial.strategy.mean), count
        given[count] = learner.executor.jobs_given
        learner.executor.close()
    assert given[1] == 0 and given[2] + given[3] > 0, given


def test_an_mlp_on_ray_with_stealing_gives_the_serial_numbers(monkeypatch):
    """policy = mlp: the flat parameters of every slot, the batched forward pass and the entropy
    term on the last layer's input, on 2 workers that hand episodes over: the serial rows and mu."""
    monkeypatch.setattr(dealing, "STEAL_AFTER_S", 0.0)
    overrides = [*STEAL_OVERRIDES, "policy=mlp", "hidden=16"]
    serial = make_learner("meps", "Hopper-v5", overrides, iterations=3)
    reference = strip_wall_clock(train_rows(serial))
    learner = ray_learner("meps", 2, "Hopper-v5", overrides, iterations=3)
    assert strip_wall_clock(train_rows(learner)) == reference
    assert np.array_equal(learner.strategy.mean, serial.strategy.mean) and serial.strategy.mean.ndim == 1


def test_a_worker_killed_while_it_runs_episodes_it_was_given_changes_nothing(monkeypatch):
    """dealing = "steal": the worker running episodes another chunk gave it is killed; they run
    again from their start elsewhere, and the rows and mu are the serial executor's."""
    monkeypatch.setattr(dealing, "STEAL_AFTER_S", 0.0)
    serial = make_learner("meps", "Hopper-v5", STEAL_OVERRIDES, iterations=6)
    reference = strip_wall_clock(train_rows(serial))
    said = []
    learner = ray_learner("meps", 2, "Hopper-v5", STEAL_OVERRIDES, iterations=6, log=said.append)
    executor, killed, stop = learner.executor, [], threading.Event()

    def kill_a_thief():
        while not stop.is_set() and not killed:
            given = [e for e in list(executor.pool.pending.values()) if getattr(e, "given", False)]
            if given:
                os.kill(given[0].slot.info["pid"], signal.SIGKILL)
                killed.append(given[0].jobs)
            time.sleep(0.001)

    watcher = threading.Thread(target=kill_a_thief)
    watcher.start()
    try:
        rows = train_rows(learner)
    finally:
        stop.set()
        watcher.join()
    assert killed and executor.workers_replaced >= 1 and any(") lost" in line for line in said), (killed, said)
    assert strip_wall_clock(rows) == reference
    assert np.array_equal(learner.strategy.mean, serial.strategy.mean)


def test_bench_continues_a_run_from_its_checkpoint(tmp_path, capsys):
    """`meps-dist bench --from LOGDIR`: the run's task, algorithm and settings, its trained policy
    (the iterations after the checkpoint's), the run directory untouched; bad input refused."""
    from meps_dist_cli.bench import bench_one, format_table
    from meps_dist_cli.cli import main

    logdir = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "--algo",
                "ars",
                "--env",
                "Swimmer-v5",
                "--iterations",
                "2",
                "--logdir",
                str(logdir),
                "--quiet",
                "--set",
                "N=2",
                "--set",
                "b=1",
                "--set",
                "max_episode_steps=40",
                "--set",
                f"noise_table_size={SMALL_TABLE}",
            ]
        )
        == 0
    )
    before = sorted((p.name, p.stat().st_mtime_ns) for p in logdir.rglob("*"))
    row = bench_one("Swimmer-v5", "ars", 2, 2, 0.2, ["dealing=static"], say=lambda *_: None, start=str(logdir))
    assert (row.task, row.algo, row.iterations, row.start) == ("Swimmer-v5", "ars", 2, str(logdir))
    assert row.timesteps == 2 * (
        2 * 2 * 40 + 40
    )  # 2 timed iterations of 2 x 2 episodes and an evaluation, 40 steps each
    assert (
        len(row.ceiling_probes) == 3 and min(row.ceiling_probes) > 0
    )  # after the warm-up and after each of 2 stretches
    assert [len(p) for p in row.ceiling_probe_workers] == [2, 2, 2] and 0 <= row.idle_equal_split < 1
    assert row.ratio == pytest.approx(row.trainer_steps_per_s / row.ceiling_steps_per_s)
    assert sum(row.stretch_steps) == row.timesteps and sum(row.stretch_walls) == pytest.approx(row.wall_s)
    assert (row.dealing, row.score_on) == ("static", "workers")  # the settings the run had, --set's included
    assert "| Swimmer-v5 | ars (dealing=static) | 2 |" in format_table([row])
    assert sorted((p.name, p.stat().st_mtime_ns) for p in logdir.rglob("*")) == before
    capsys.readouterr()
    assert main(["bench", "--from", str(logdir), "--task", "Hopper-v5"]) == 2
    assert "is a run on Swimmer-v5; drop --task" in capsys.readouterr().err
    assert main(["bench", "--from", str(tmp_path / "nothing")]) == 2
    assert "nothing" in capsys.readouterr().err
