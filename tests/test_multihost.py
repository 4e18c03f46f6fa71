"""Two hosts on one machine: network namespaces joined by a veth pair, each with its own address.
A Ray head runs in host A, a worker node in host B, both with token authentication on (README,
On a Ray cluster); training uses actors on both; then host B's Ray processes are killed mid-run,
and the run must go on on A's workers, until it is stopped, with the mu of an undisturbed run.
Namespaces and processes are removed afterwards, also on failure."""

import os
import signal
import subprocess
import uuid

import numpy as np
import pytest

from meps_dist.engine.run_dir import read_metrics

from cluster_util import BIN, free_port, start_ray, stop_ray, token_env, token_file, wait_for
from conftest import make_learner, train_rows

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(os.geteuid() != 0, reason="network namespaces need root (CI runs as root)"),
]

SUBNET = "10.213.{}.{}"
OVERRIDES = ["N=4", "b=2", "M=1"]


def sh(*args):
    subprocess.run(list(args), check=True, capture_output=True, timeout=30)


@pytest.fixture
def two_hosts():
    tag = uuid.uuid4().hex[:6]
    octet = int(tag[:2], 16) % 200 + 20
    hosts = {"a": f"mepsa{tag}", "b": f"mepsb{tag}"}
    addresses = {"a": SUBNET.format(octet, 1), "b": SUBNET.format(octet, 2)}
    veth = {"a": f"va{tag}", "b": f"vb{tag}"}
    created = []
    try:
        for side in "ab":
            sh("ip", "netns", "add", hosts[side])
            created.append(hosts[side])
        sh("ip", "link", "add", veth["a"], "type", "veth", "peer", "name", veth["b"])
        for side in "ab":
            sh("ip", "link", "set", veth[side], "netns", hosts[side])
            sh("ip", "-n", hosts[side], "addr", "add", f"{addresses[side]}/24", "dev", veth[side])
            sh("ip", "-n", hosts[side], "link", "set", veth[side], "up")
            sh("ip", "-n", hosts[side], "link", "set", "lo", "up")
        yield hosts, addresses
    finally:
        for name in created:
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=30)


class Cluster:
    """Ray nodes and a meps-dist driver in the two hosts, token authentication on; `close` ends
    exactly what it started (the driver by its process group, the nodes by stop_ray)."""

    def __init__(self, hosts, addresses, tmp_path):
        self.addresses, self.tmp = addresses, tmp_path
        self.ns = {side: ["ip", "netns", "exec", hosts[side]] for side in "ab"}
        self.env = token_env(token_file(tmp_path))
        self.port = free_port()
        self.head_address = f"{addresses['a']}:{self.port}"
        self.procs = []
        self.logdir, self.driver_log = tmp_path / "run", tmp_path / "driver.log"

    def node(self, side):
        args = (
            ["--head", f"--port={self.port}", "--include-dashboard=false"]
            if side == "a"
            else [f"--address={self.head_address}"]
        )
        proc = start_ray(
            [
                *args,
                f"--node-ip-address={self.addresses[side]}",
                "--num-cpus=2",
                f"--temp-dir=/tmp/meps-mh-{side}-{self.port}",
            ],
            self.env,
            self.tmp / f"node-{side}.log",
            prefix=self.ns[side],
        )
        self.procs.append(proc)
        return proc

    def train(self, iterations, extra=()):
        with open(self.driver_log, "w") as log:
            self.driver = subprocess.Popen(
                [
                    *self.ns["a"],
                    str(BIN / "meps-dist"),
                    "train",
                    "--algo",
                    "meps",
                    "--env",
                    "Swimmer-v5",
                    "--iterations",
                    str(iterations),
                    *sum((["--set", o] for o in [*OVERRIDES, *extra]), []),
                    "--set",
                    "noise_table_size=200000",
                    "--executor",
                    "ray",
                    "--workers",
                    "4",
                    "--ray-address",
                    self.head_address,
                    "--logdir",
                    str(self.logdir),
                ],
                env=self.env,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        self.procs.append(self.driver)

    def wait_for_rows(self, rows):
        wait_for(
            lambda: (self.logdir / "metrics.jsonl").exists() and len(read_metrics(self.logdir)) >= rows,
            300,
            f"{rows} iterations",
            0.2,
        )

    def stop(self):
        """SIGTERM the driver, which stops after the current iteration and saves policy_last.npz;
        its output."""
        os.killpg(self.driver.pid, signal.SIGTERM)
        assert self.driver.wait(timeout=300) == 143, self.driver_log.read_text()[-4000:]
        return self.driver_log.read_text()

    def close(self):
        for proc in reversed(self.procs):
            if proc is getattr(self, "driver", None):
                if proc.poll() is None:
                    os.killpg(proc.pid, 9)
                    proc.wait(timeout=10)
            else:
                stop_ray(proc)

    def rows_with_the_serial_mu(self, ceiling):
        """The run's metrics rows, checked: iterations 1, 2, ... short of `ceiling`, and its last
        mu the serial executor's after as many iterations."""
        rows = read_metrics(self.logdir)
        assert [r["iteration"] for r in rows] == list(range(1, len(rows) + 1)) and len(rows) < ceiling
        reference = make_learner("meps", "Swimmer-v5", OVERRIDES, iterations=len(rows))
        train_rows(reference)
        assert np.array_equal(np.load(self.logdir / "policy_last.npz")["mu"], reference.strategy.mean)
        return rows


CEILING = 1000  # iterations: the run is stopped (SIGTERM) once it has done what the test needs


def test_a_worker_host_that_joins_mid_run_is_used_and_its_loss_survived_with_the_numbers_kept(two_hosts, tmp_path):
    """--workers 4 on a head of 2 CPUs: 2 workers start, 2 wait; host B joins after two
    iterations, its workers start and take jobs; three iterations later host B's whole Ray
    process group is SIGKILLed: both its workers are reported lost and the run goes on on host A
    (the scorer stays beside the driver); stopped two iterations later, its mu is the serial
    executor's after as many iterations. (One run for both, joining and losing a host: each
    cluster of two hosts costs half a minute to start.)"""
    hosts, addresses = two_hosts
    cluster = Cluster(hosts, addresses, tmp_path)

    def log_lines():
        return cluster.driver_log.read_text().splitlines()

    def joined():
        return [line for line in log_lines() if f"{addresses['b']}, pid" in line and "started" in line][1:]

    def lost():
        return [line for line in log_lines() if " lost (" in line]

    try:
        cluster.node("a")
        cluster.train(CEILING, extra=["score_on=scorer"])  # (the scorer must stay beside the driver, on host A)
        cluster.wait_for_rows(2)
        worker_node = cluster.node("b")
        wait_for(joined, 300, "host B's two workers", 0.5)
        cluster.wait_for_rows(len(read_metrics(cluster.logdir)) + 3)
        assert not lost(), lost()
        stop_ray(worker_node, grace_s=0)  # SIGKILL host B's whole Ray process group mid-run
        # NOTE: a fixed iteration count raced here: iterations of 0.7 s could all be done before
        # the run's next call to host B's workers, and then nothing was lost
        wait_for(lambda: len(lost()) >= 2, 300, "both of host B's workers reported lost", 0.5)
        cluster.wait_for_rows(len(read_metrics(cluster.logdir)) + 2)  # and the run goes on without them
        out = cluster.stop()
    finally:
        cluster.close()

    lines = out.splitlines()
    assert any(
        "more than the cluster's 2 CPUs; using 2 workers now, the other 2 when nodes" in line for line in lines
    ), lines
    assert "4 workers now" in joined()[-1]
    assert f"{addresses['a']}, pid" in out and f"{addresses['b']}, pid" in out, out[:2000]
    assert all(addresses["b"] in line for line in lost()), out[-3000:]
    assert not any(line.startswith("meps-dist: scorer (") for line in lost()), out[-3000:]  # it lives beside the driver
    cluster.rows_with_the_serial_mu(CEILING)
