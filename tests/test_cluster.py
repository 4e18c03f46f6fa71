"""A real cluster, used as users use it: `ray start --head` with token authentication on (README,
On a Ray cluster), `ray job submit --working-dir .` of a training run and of a sweep with the
token, and the same submissions and a `meps-dist train --ray-address` without it or with a wrong
one, which must be refused before anything runs. With authentication off in the head, the tests
of a client without authentication and of the bare HTTP request fail (checked by hand: the job
then runs); a token-mode client without the right token refuses on its own side either way."""

import json
import subprocess
import time
import urllib.error
import urllib.request

import pytest

from meps_dist.engine.run_dir import read_metrics

from cluster_util import (
    BIN,
    REPO,
    head_args,
    ray_env,
    start_ray,
    stop_ray,
    token_env,
    token_file,
    tokenless_env,
    wait_for,
)

pytestmark = pytest.mark.slow

SHORT_RUN = [
    "--algo",
    "ars",
    "--env",
    "Swimmer-v5",
    "--iterations",
    "3",
    "--set",
    "N=2",
    "--set",
    "b=2",
    "--executor",
    "ray",
    "--workers",
    "2",
]


@pytest.fixture(scope="module")
def head(tmp_path_factory):
    """A loopback head with token authentication, every port a free one."""
    tmp = tmp_path_factory.mktemp("head")
    token = token_file(tmp)
    env = token_env(token, RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")
    args, addresses = head_args(tmp, dashboard=True)
    proc = start_ray(args, env, tmp / "head.log")
    dashboard = addresses["dashboard"]
    try:

        def agent_ready():  # the job agent needs a few seconds after `ray start`
            probe = subprocess.run(
                [str(BIN / "ray"), "job", "list", "--address", dashboard], env=env, capture_output=True, timeout=60
            )
            return probe.returncode == 0

        wait_for(agent_ready, 120, "the Ray job agent")
        yield {
            "gcs": addresses["gcs"],
            "dashboard": dashboard,
            "env": env,
            "token": token,
            "tmp": tmp,
            "log": tmp / "head.log",
        }
    finally:
        stop_ray(proc)


def submit(head, *entrypoint, env=None, retry_no_agent=True):
    # NOTE: `ray job list` can answer before the head's job agent takes jobs; on a loaded machine
    # the first submit is then refused with "No available agent": try again
    deadline = time.monotonic() + 180
    while True:
        done = subprocess.run(
            [
                str(BIN / "ray"),
                "job",
                "submit",
                "--address",
                head["dashboard"],
                "--working-dir",
                str(REPO),
                "--",
                *entrypoint,
            ],
            env=env or head["env"],
            capture_output=True,
            text=True,
            timeout=600,
        )
        if not retry_no_agent or "No available agent" not in done.stdout + done.stderr or time.monotonic() > deadline:
            return done
        time.sleep(3)


def job_entrypoints(head) -> list[str]:
    listed = subprocess.run(
        [
            str(BIN / "python"),
            "-c",
            (
                "import json, sys; from ray.job_submission import JobSubmissionClient; "
                "print(json.dumps(sorted(j.entrypoint for j in JobSubmissionClient(sys.argv[1]).list_jobs())))"
            ),
            head["dashboard"],
        ],
        env=head["env"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert listed.returncode == 0, listed.stderr[-2000:]
    return json.loads(listed.stdout.strip().splitlines()[-1])


def test_the_head_runs_with_token_authentication_and_keeps_the_token_out_of_its_logs(head):
    log = head["log"].read_text()
    assert "Token authentication is disabled" not in log, log[-2000:]
    secret = head["token"].read_text().strip()
    assert secret not in log


def test_ray_job_submit_with_the_token_trains_and_sweeps(head, tmp_path):
    logdir = tmp_path / "run"
    submitted = submit(head, "meps-dist", "train", *SHORT_RUN, "--logdir", str(logdir))
    assert submitted.returncode == 0, submitted.stdout[-3000:] + submitted.stderr[-3000:]
    assert "succeeded" in submitted.stdout + submitted.stderr
    assert "2 Ray workers" in submitted.stdout
    rows = read_metrics(logdir)
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    assert rows[-1]["timesteps"] == 3 * (2 * 2 + 1) * 1000
    assert (logdir / "policy_final.npz").exists()
    assert head["token"].read_text().strip() not in (logdir / "config.json").read_text()

    # an experiment spec (its seed 1: two runs, at once), submitted the same way: its runs share the
    # job's cluster (the entrypoint is a shell command: Ray quotes the glob)
    root = tmp_path / "runs"
    swept = submit(head, "meps-dist", "sweep", "experiments/specs/smoke.toml", "--root", str(root), "--only", "*__s1")
    assert swept.returncode == 0, swept.stdout[-3000:] + swept.stderr[-3000:]
    assert "(joined)" in swept.stdout and "2 run(s) at a time" in swept.stdout and swept.stdout.count("\ndone ") == 2
    for run in ("ars__s1", "meps__s1"):
        assert (root / "smoke" / f"meps_dist-LinearTarget-v0__{run}" / "policy_final.npz").exists()
    assert not (root / "smoke" / "meps_dist-LinearTarget-v0__ars__s2").exists()


CREDENTIALS = ["client without authentication", "no token", "wrong token"]


def client_env(tmp_path, credentials):
    """What a stranger's client (Ray with authentication off: the case that matters, and the one
    that fails when the head's authentication is off), or a user's without the right token, sends."""
    if credentials == "client without authentication":
        return ray_env(RAY_AUTH_MODE="disabled", HOME=str(tmp_path))
    if credentials == "no token":  # a token-mode client refuses to send nothing, before the head sees it
        return tokenless_env(tmp_path / "home")
    return token_env(token_file(tmp_path))  # another random token


def test_the_job_api_refuses_a_request_without_the_token(head):
    for method, path in (("GET", "/api/jobs/"), ("POST", "/api/jobs/")):
        request = urllib.request.Request(
            head["dashboard"] + path,
            method=method,
            data=b"{}" if method == "POST" else None,
            headers={"Content-Type": "application/json"},
        )
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(request, timeout=30)
        assert refused.value.code in (401, 403), (method, path, refused.value.code)


@pytest.mark.parametrize("credentials", CREDENTIALS)
def test_a_submission_without_the_right_token_is_refused_and_runs_nothing(head, tmp_path, credentials):
    env = client_env(tmp_path, credentials)
    before = job_entrypoints(head)
    logdir = tmp_path / "run"
    refused = submit(head, "meps-dist", "train", *SHORT_RUN, "--logdir", str(logdir), env=env, retry_no_agent=False)
    said = refused.stdout + refused.stderr
    assert refused.returncode != 0, said[-3000:]
    assert "uthenticat" in said or "token" in said.lower(), said[-3000:]
    assert job_entrypoints(head) == before, "a refused submission left a job behind"
    assert not logdir.exists()


@pytest.mark.parametrize("credentials", CREDENTIALS)
def test_train_joining_without_the_right_token_fails_fast_with_rays_reason(head, tmp_path, credentials):
    env = client_env(tmp_path, credentials)
    logdir = tmp_path / "run"
    started = time.monotonic()
    joined = subprocess.run(
        [str(BIN / "meps-dist"), "train", *SHORT_RUN, "--ray-address", head["gcs"], "--logdir", str(logdir)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    elapsed = time.monotonic() - started
    assert joined.returncode == 2, joined.stdout[-2000:] + joined.stderr[-2000:]
    assert "could not authenticate to the Ray cluster" in joined.stderr, joined.stderr[-2000:]
    assert "RAY_AUTH_TOKEN_PATH" in joined.stderr  # Ray's own how-to-fix, passed on
    assert elapsed < 60, f"{elapsed:.0f} s to refuse"  # about 3 s here with imports; bounded, not tight
    assert not (logdir / "metrics.jsonl").exists()
