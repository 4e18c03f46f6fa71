"""The policies: the static linear policy a = theta^T s on the normalised observation (paper eq.
3), and a multilayer perceptron; both are one flat parameter vector to the strategies.

`PolicyShape` says which, and how its parameters lie in theta: for the linear policy theta is the
(obs_dim, act_dim) matrix itself, as ever; for an MLP it is a vector, layer after layer, each
layer's weights (fan_in x fan_out, row-major, so that the layer is x @ W) then its bias.
`forward` runs a batch of rows, each with its own parameters, in one numpy expression per layer:
a row's numbers do not depend on the other rows (tests/test_policy.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

POLICIES = ("linear", "mlp")
ACTIVATIONS = ("tanh", "relu")


@dataclass(frozen=True)
class PolicyShape:
    """A policy family and its sizes. `bias`: a bias in every layer (the linear policy has none)."""

    obs_dim: int
    act_dim: int
    family: str = "linear"
    hidden: tuple[int, ...] = ()
    activation: str = "tanh"
    bias: bool = False

    def __post_init__(self):
        if self.obs_dim < 1 or self.act_dim < 1:
            raise ValueError(f"a policy needs obs_dim and act_dim >= 1, not {self.obs_dim} and {self.act_dim}")
        if self.family not in POLICIES:
            raise ValueError(f"unknown policy {self.family!r}; choose one of {', '.join(POLICIES)}")
        if self.family == "linear" and (self.hidden or self.bias):
            raise ValueError("the linear policy has no hidden layers and no bias; use policy=mlp for those")
        if self.family == "mlp" and (not self.hidden or min(self.hidden) < 1):
            raise ValueError(f"an mlp policy needs hidden layer sizes >= 1 (hidden=64,64), not {self.hidden}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {self.activation!r}; choose one of {', '.join(ACTIVATIONS)}")

    @property
    def linear(self) -> bool:
        return self.family == "linear"

    @cached_property
    def layers(self) -> list[tuple[int, int, int, int]]:
        """(offset of W, fan_in, fan_out, offset of b or -1) per layer, in theta's flat order."""
        sizes, out, offset = (self.obs_dim, *self.hidden, self.act_dim), [], 0
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            w, offset = offset, offset + fan_in * fan_out
            b = offset if self.bias else -1
            offset += fan_out if self.bias else 0
            out.append((w, fan_in, fan_out, b))
        return out

    @property
    def size(self) -> int:
        w, fan_in, fan_out, b = self.layers[-1]
        return (b + fan_out) if b >= 0 else (w + fan_in * fan_out)

    @property
    def param_shape(self) -> tuple[int, ...]:
        return (self.obs_dim, self.act_dim) if self.linear else (self.size,)

    @property
    def feature_dim(self) -> int:
        """The size of the last layer's input: the observation's for the linear policy."""
        return self.hidden[-1] if self.hidden else self.obs_dim

    def initial(self, seed: int) -> np.ndarray:
        """The first mean. Linear: zeros (ARS, the paper). MLP: each hidden layer's weights drawn
        N(0, 1/fan_in) (LeCun's normal, unit-variance activations at the start), from `seed`; biases
        and the last layer zero, so that the first policy's action is 0, as the linear policy's."""
        theta = np.zeros(self.param_shape)
        if self.linear:
            return theta
        rng = np.random.Generator(np.random.PCG64(seed))
        for w, fan_in, fan_out, _ in self.layers[:-1]:
            theta[w : w + fan_in * fan_out] = rng.standard_normal(fan_in * fan_out) / math.sqrt(fan_in)
        return theta

    def forward(self, theta: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(actions (n, act_dim), the last layer's input features (n, feature_dim)) for rows of
        parameters theta (n, size) and normalised observations s (n, obs_dim). An MLP only."""
        x = s[:, None, :]
        last = len(self.layers) - 1
        features = x
        for i, (w, fan_in, fan_out, b) in enumerate(self.layers):
            x = np.matmul(x, theta[:, w : w + fan_in * fan_out].reshape(-1, fan_in, fan_out))
            if b >= 0:
                x += theta[:, None, b : b + fan_out]
            if i < last:
                x = np.tanh(x) if self.activation == "tanh" else np.maximum(x, 0.0)
                features = x
        return x[:, 0, :], features[:, 0, :]

    def describe(self) -> str:
        if self.linear:
            return f"linear {self.obs_dim} -> {self.act_dim}"
        sizes = " -> ".join(str(n) for n in (self.obs_dim, *self.hidden, self.act_dim))
        return f"mlp {sizes} ({self.activation}{', biases' if self.bias else ''}; {self.size:,} parameters)"

    def to_json(self) -> dict:
        return {
            "family": self.family,
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "hidden": list(self.hidden),
            "activation": self.activation,
            "bias": self.bias,
        }

    @classmethod
    def from_json(cls, obs_dim: int, act_dim: int, saved: dict | None) -> "PolicyShape":
        """The shape a policy file or checkpoint records; a file from before policies had families
        records none, and is the linear policy."""
        if not saved:
            return cls(obs_dim, act_dim)
        return cls(
            obs_dim,
            act_dim,
            saved["family"],
            tuple(int(n) for n in saved.get("hidden", ())),
            saved.get("activation", "tanh"),
            bool(saved.get("bias", False)),
        )


def policy_action(shape: PolicyShape, theta: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The action of one set of parameters at normalised observations s (..., obs_dim): the same
    expressions, row by row, as the rollouts' (core/rollout.py)."""
    if shape.linear:
        return act(theta, s)
    rows = np.reshape(s, (-1, shape.obs_dim))
    actions, _ = shape.forward(np.broadcast_to(theta.reshape(1, -1), (rows.shape[0], theta.size)), rows)
    return actions.reshape(*np.shape(s)[:-1], shape.act_dim)


def normalise(obs: np.ndarray, obs_mean: np.ndarray, obs_std: np.ndarray) -> np.ndarray:
    """z-score normalisation with a frozen (mean, std); an infinite std maps a feature to 0."""
    return (obs - obs_mean) / obs_std


def act(theta: np.ndarray, s: np.ndarray) -> np.ndarray:
    """a = theta^T s for theta of shape (obs_dim, act_dim)."""
    return s @ theta


def policy_theta(
    mu: np.ndarray,
    noise: np.ndarray | None,
    sign: int,
    sigma: float,
    params: np.ndarray | None,
    param_std: float,
    draw_seed: int,
) -> np.ndarray:
    """The parameters one rollout runs: base (params or mu + sign*sigma*noise) + param_std * xi."""
    shape = mu.shape
    if params is not None:
        theta = np.array(params, dtype=np.float64).reshape(shape)
    else:
        theta = np.array(mu, dtype=np.float64)
        if noise is not None and sign != 0:
            theta += (sign * sigma) * noise.astype(np.float64).reshape(shape)
    if param_std > 0:
        xi = np.random.Generator(np.random.PCG64(draw_seed)).standard_normal(theta.size)
        theta += param_std * xi.reshape(shape)
    return theta
