"""The one place meps-dist connects to a Ray cluster, or starts a local one.

`cluster(address, cpus)` is a context manager used by train (through the Ray executor), bench
and sweep: it joins the cluster at `address` (or RAY_ADDRESS, as `ray job submit` sets it), or
starts a local cluster of `cpus` CPUs on loopback, and shuts down only a cluster it started.
Ray is imported here, after the loopback setting it reads at import.
"""

from __future__ import annotations

import contextlib
import ipaddress
import os
import socket
from typing import Iterator

from meps_dist.errors import MepsError


def _on_loopback(address: str) -> bool:
    host = (address.removeprefix("ray://").rpartition(":")[0] or address).strip("[]")
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def use_loopback_unless_joining(address: str | None = None) -> None:
    """A local cluster stays on 127.0.0.1. Ray reads this when it is imported, so it
    is set before the first `import ray`; a process that joins a cluster keeps Ray's choice of
    address (the other hosts must reach it), unless the cluster's address is a loopback one."""
    # NOTE: without it, Ray rewrites a loopback GCS address to this host's network address, where a
    # head bound to loopback does not answer: a join with a wrong token then hung for minutes
    joining = [a for a in (address, os.environ.get("RAY_ADDRESS")) if a and a != "local"]  # "local": start one
    if all(_on_loopback(a) for a in joining):
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")


def _host_port(address: str) -> tuple[str, int]:
    """(host, port) of a HOST:PORT address, or a MepsError that says what the option takes."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not (port.isdigit() and 0 < int(port) < 65536):
        raise MepsError(
            f"Ray address {address!r} is not HOST:PORT: give the head's GCS address, e.g. --ray-address "
            f"127.0.0.1:6379 (the port `ray start --head` printed, 6379 by default), or 'auto' for the cluster "
            f"started on this machine"
        )
    return host.strip("[]") or "127.0.0.1", int(port)


def _check_reachable(address: str, timeout_s: float = 3.0) -> None:
    host, port = _host_port(address)
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise MepsError(
            f"cannot reach the Ray cluster at {address!r} ({exc}); start one with `ray start --head`, "
            f"check the address (host:port of the head's GCS, default port 6379), or drop --ray-address "
            f"and unset RAY_ADDRESS to run on a local cluster"
        ) from None


def connect(address: str | None, cpus: int) -> bool:
    """Join the cluster at `address` (or RAY_ADDRESS); else start a local one with `cpus` CPUs on
    loopback. Returns True when this call started Ray (and so must shut it down)."""
    use_loopback_unless_joining(address)
    import ray

    if ray.is_initialized():
        return False
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address and address.startswith(("http://", "https://")):
        raise MepsError(
            f"Ray address {address!r} is the dashboard / job-submission address; meps-dist joins a cluster "
            f"at its GCS address, HOST:6379 (--ray-address HOST:6379), or is submitted with `ray job submit`"
        )
    if address and address not in ("auto", "local"):
        _check_reachable(address)
    if address and address != "local":
        try:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
        except ray.exceptions.AuthenticationError as exc:
            raise MepsError(
                f"could not authenticate to the Ray cluster at {address!r} (no token here, or not the cluster's): "
                f"{str(exc).rstrip('.')}. meps-dist passes Ray's token settings on unchanged "
                f"(RAY_AUTH_MODE, RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH, ~/.ray/auth_token; docs/cluster.md)"
            ) from None
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise MepsError(
                f"could not join the Ray cluster at {address!r}: {exc}. Is a Ray head (`ray start --head`) "
                f"running there, with the same Ray version ({ray.__version__})?"
            ) from None
        return False
    ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False, configure_logging=False)
    return True


def shutdown() -> None:
    import ray

    if ray.is_initialized():
        ray.shutdown()


@contextlib.contextmanager
def cluster(address: str | None, cpus: int) -> Iterator[int]:
    """Connected to a cluster for the body; yields its CPU count. A cluster started here is shut
    down at the end, one joined is left running."""
    started = connect(address, cpus)
    try:
        import ray

        yield int(ray.cluster_resources().get("CPU", 0))
    finally:
        if started:
            shutdown()
