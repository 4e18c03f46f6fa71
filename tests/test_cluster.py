"""A real cluster, used as users use it: `ray start --head`, `ray job submit --working-dir .` of a
training run and of a sweep."""

import subprocess
import time

import pytest

from meps_dist.engine.run_dir import read_metrics

from cluster_util import BIN, REPO, free_port, ray_env, start_ray, stop_ray, wait_for

pytestmark = pytest.mark.slow


def test_ray_job_submit_trains_on_a_loopback_head_node(tmp_path):
    gcs_port, dashboard_port = free_port(), free_port()
    env = ray_env(RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    temp_dir = f"/tmp/meps-ray-{gcs_port}"  # short: Ray's socket paths must fit in 107 characters
    # NOTE: every port the head binds is a free one, not Ray's fixed defaults: with another Ray on
    # this machine (a user's, a sweep's), the dashboard agent found its default port 52365 taken,
    # disabled its HTTP service, and every job submit was refused with "No available agent"
    ports = [f"--{name}={free_port()}" for name in (
        "dashboard-agent-listen-port", "dashboard-agent-grpc-port", "runtime-env-agent-port", "metrics-export-port",
        "ray-client-server-port", "node-manager-port", "object-manager-port")]
    head = start_ray(
        ["--head", f"--port={gcs_port}", "--num-cpus=2", "--dashboard-host=127.0.0.1",
         f"--dashboard-port={dashboard_port}", f"--temp-dir={temp_dir}", *ports],
        env, tmp_path / "head.log",
    )
    address = f"http://127.0.0.1:{dashboard_port}"
    try:
        def agent_ready():  # the job agent needs a few seconds after `ray start`
            probe = subprocess.run([str(BIN / "ray"), "job", "list", "--address", address], env=env, capture_output=True, timeout=60)
            return probe.returncode == 0

        wait_for(agent_ready, 120, "the Ray job agent")

        def submit(*entrypoint):
            # NOTE: `ray job list` can answer before the head's job agent takes jobs; on a loaded
            # machine the first submit is then refused with "No available agent": try again
            deadline = time.monotonic() + 180
            while True:
                done = subprocess.run([str(BIN / "ray"), "job", "submit", "--address", address, "--working-dir", str(REPO),
                                       "--", *entrypoint], env=env, capture_output=True, text=True, timeout=600)
                if "No available agent" not in done.stdout + done.stderr or time.monotonic() > deadline:
                    return done
                time.sleep(3)

        logdir = tmp_path / "run"
        submitted = submit("meps-dist", "train", "--algo", "ars", "--env", "Swimmer-v5", "--iterations", "3",
                           "--set", "N=2", "--set", "b=2", "--executor", "ray", "--workers", "2", "--logdir", str(logdir))
        assert submitted.returncode == 0, submitted.stdout[-3000:] + submitted.stderr[-3000:]
        assert "succeeded" in submitted.stdout + submitted.stderr
        assert "2 Ray workers" in submitted.stdout
        rows = read_metrics(logdir)
        assert [r["iteration"] for r in rows] == [1, 2, 3]
        assert rows[-1]["timesteps"] == 3 * (2 * 2 + 1) * 1000
        assert (logdir / "policy_final.npz").exists()

        # a whole experiment spec, submitted the same way: its runs share the job's cluster
        root = tmp_path / "runs"
        swept = submit("meps-dist", "sweep", "experiments/specs/smoke.toml", "--root", str(root))
        assert swept.returncode == 0, swept.stdout[-3000:] + swept.stderr[-3000:]
        assert "(joined)" in swept.stdout and "2 run(s) at a time" in swept.stdout and swept.stdout.count("\ndone ") == 4
        for run in ("ars__s1", "ars__s2", "meps__s1", "meps__s2"):
            assert (root / "smoke" / f"meps_dist-LinearTarget-v0__{run}" / "policy_final.npz").exists()
    finally:
        stop_ray(head)
