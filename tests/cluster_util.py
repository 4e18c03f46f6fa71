"""Ray clusters started the way users start them (`ray start`, token authentication on as the
README says), each in its own process session so that the test ends exactly the processes it
started, by process group, and nothing else."""

from __future__ import annotations

import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def ray_env(**extra) -> dict:
    env = dict(os.environ)
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    for name in ("RAY_ADDRESS", "RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH"):
        env.pop(name, None)
    # NOTE: set by local clusters earlier in the same pytest process; it forbids multi-node clusters
    env.pop("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", None)
    env.update(extra)
    return env


def token_file(directory: Path) -> Path:
    """A fresh random token, readable by its owner only: the test's cluster never depends on (or
    writes) the user's ~/.ray/auth_token."""
    path = directory / "ray_auth_token"
    path.write_text(secrets.token_hex(32))
    path.chmod(0o600)
    return path


def token_env(token: Path, **extra) -> dict:
    """The environment of a node or client of a token-authenticated cluster (README recipe)."""
    return ray_env(RAY_AUTH_MODE="token", RAY_AUTH_TOKEN_PATH=str(token), **extra)


def tokenless_env(home: Path, **extra) -> dict:
    """A client in token mode with no token at all: no RAY_AUTH_TOKEN(_PATH) and a HOME without
    .ray/auth_token, as on a machine the token was never copied to."""
    home.mkdir(parents=True, exist_ok=True)
    return ray_env(RAY_AUTH_MODE="token", HOME=str(home), **extra)


def start_ray(args: list[str], env: dict, log: Path, prefix: list[str] = ()) -> subprocess.Popen:
    """`ray start --block ...` in a new session; stop it with stop_ray."""
    with open(log, "w") as fh:
        return subprocess.Popen(
            [*prefix, str(BIN / "ray"), "start", "--block", "--disable-usage-stats", *args],
            env=env,
            stdout=fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )


def stop_ray(proc: subprocess.Popen, grace_s: float = 15.0) -> None:
    """SIGTERM the `ray start --block` process (it ends what it started), then SIGKILL its group."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            pass
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(timeout=10)


def wait_for(check, timeout_s: float, what: str, interval_s: float = 2.0):
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        last = check()
        if last:
            return last
        time.sleep(interval_s)
    raise TimeoutError(f"{what} not ready after {timeout_s:.0f} s (last: {last!r})")


def head_args(tmp: Path, *, dashboard: bool) -> tuple[list[str], dict]:
    """`ray start` arguments for a loopback head on 2 CPUs whose every port is a free one, and its
    addresses ({"gcs": HOST:PORT, "dashboard": URL or None})."""
    gcs_port = free_port()
    # NOTE: every port the head binds is a free one, not Ray's fixed defaults: with another Ray on
    # this machine (a user's, a sweep's), the dashboard agent found its default port 52365 taken,
    # retried for 3 s, disabled its HTTP service, and every job submit was refused with "No available agent"
    ports = [
        f"--{name}={free_port()}"
        for name in (
            "dashboard-agent-listen-port",
            "dashboard-agent-grpc-port",
            "runtime-env-agent-port",
            "metrics-export-port",
            "ray-client-server-port",
            "node-manager-port",
            "object-manager-port",
        )
    ]
    addresses = {"gcs": f"127.0.0.1:{gcs_port}", "dashboard": None}
    if dashboard:
        dashboard_port = free_port()
        ports += ["--dashboard-host=127.0.0.1", f"--dashboard-port={dashboard_port}"]
        addresses["dashboard"] = f"http://127.0.0.1:{dashboard_port}"
    else:
        ports.append("--include-dashboard=false")
    args = ["--head", f"--port={gcs_port}", "--num-cpus=2", f"--temp-dir=/tmp/meps-ray-{gcs_port}", *ports]
    return args, addresses  # (the temp dir short: Ray's socket paths have a length limit)
