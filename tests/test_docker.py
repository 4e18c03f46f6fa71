"""docker/ cannot be built here (no Docker engine); check that it agrees with the project."""

import re
import tomllib
from importlib import metadata
from pathlib import Path

import yaml
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parent.parent
DOCKERFILE = (ROOT / "docker" / "Dockerfile").read_text()
COMPOSE = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def arg(name):
    return re.search(rf"^ARG {name}=(\S+)$", DOCKERFILE, re.M).group(1)


def test_dockerfile_installs_this_package_with_a_ray_pin_inside_the_project_range():
    ray_req = next(Requirement(r) for r in PYPROJECT["project"]["dependencies"] if Requirement(r).name == "ray")
    assert ray_req.specifier.contains(arg("RAY_VERSION")), (arg("RAY_VERSION"), str(ray_req.specifier))
    assert arg("RAY_VERSION") == metadata.version("ray"), "the image pins another Ray than the tests ran with"
    assert arg("MEPS_DIST_VERSION") == PYPROJECT["project"]["version"]
    python = re.search(r"^FROM python:(\d+\.\d+)", DOCKERFILE, re.M).group(1)
    assert tuple(map(int, python.split("."))) >= (3, 11)
    for package in (p.rstrip("*") for p in PYPROJECT["tool"]["setuptools"]["packages"]["find"]["include"]):
        assert re.search(rf"^COPY {package} ", DOCKERFILE, re.M), f"the image lacks the package {package}"
    # the extras pyproject asks of Ray (tune: sweeps and searches), pinned to the tested version
    extras = ",".join(sorted(ray_req.extras))
    assert re.search(rf'^RUN pip install .* \. "ray\[{extras}\]==\$\{{RAY_VERSION\}}"', DOCKERFILE, re.M), extras


def test_compose_runs_a_head_and_two_workers_from_that_image():
    services = COMPOSE["services"]
    assert set(services) == {"head", "worker-1", "worker-2"}
    images = {s["image"] for s in services.values()}
    assert images == {f"meps-dist:{PYPROJECT['project']['version']}"}
    assert services["head"]["build"]["dockerfile"] == "docker/Dockerfile"
    head_cmd = services["head"]["command"]
    assert head_cmd[:3] == ["ray", "start", "--head"] and "--port=6379" in head_cmd and "--block" in head_cmd
    for name in ("worker-1", "worker-2"):
        cmd = services[name]["command"]
        assert cmd[:2] == ["ray", "start"] and "--address=head:6379" in cmd and "--block" in cmd
        assert services[name]["depends_on"] == ["head"]
    assert "127.0.0.1:8265:8265" in services["head"]["ports"]


def test_every_node_runs_with_token_authentication_and_the_token_stays_out_of_the_repo():
    assert re.search(r"^ENV RAY_AUTH_MODE=token$", DOCKERFILE, re.M)
    assert not re.search(r"^(ENV|ARG)[^\n]*RAY_AUTH_TOKEN", DOCKERFILE, re.M), "a token baked into the image"
    for name, service in COMPOSE["services"].items():
        env = service["environment"]
        assert env["RAY_AUTH_MODE"] == "token", name
        assert env["RAY_AUTH_TOKEN_PATH"] == "/run/secrets/ray_auth_token" and "RAY_AUTH_TOKEN" not in env, name
        assert service["secrets"] == ["ray_auth_token"], name
    source = COMPOSE["secrets"]["ray_auth_token"]["file"]
    assert source.startswith("${HOME}/"), f"the token secret {source!r} should come from outside the repository"
