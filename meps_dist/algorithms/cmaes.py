"""CMA-ES through pycma's ask/tell, wrapped so that it behaves like the other strategies.

pycma minimises, so the adapter negates the (penalised) returns. It gets its normal draws from a
generator of the seed plan, never numpy's global RNG, writes no files and prints nothing.
Candidates are explicit parameter vectors, so CMA-ES is the one algorithm whose jobs carry d
floats each instead of a noise-table offset.

Mapping of the paper's Table IV: population -> popsize; "initial variance" -> sigma0, pycma's
initial step size (a standard deviation; the table's word is kept as the value); "learning rate"
-> CMA_cmean, pycma's learning rate of the mean (1 is pycma's default); "weight decay" -> an L2
penalty weight_decay * ||theta||^2 subtracted from the return before ranking.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from meps_dist.algorithms.base import RolloutNeeds, Strategy
from meps_dist.fields import doc_field, require
from meps_dist.core.messages import Candidate


@dataclass(frozen=True)
class CMAESConfig:
    """CMA-ES hyperparameters (paper Table IV); defaults are pycma's."""

    population: int | None = doc_field(None, "popsize (lambda); default pycma's 4 + 3 ln(d)")
    sigma0: float = doc_field(0.5, "initial step size of the search distribution")
    mean_lr: float = doc_field(1.0, "pycma CMA_cmean: learning rate of the mean (Table IV's 'learning rate')")
    weight_decay: float = doc_field(0.0, "L2 penalty weight_decay * ||theta||^2 on the returns")
    reward_shift: float = doc_field(0.0, "subtracted from each step's reward in training")
    normalize_obs: bool = doc_field(True, "z-score observation normalisation")
    diagonal: bool = doc_field(
        False,
        "pycma CMA_diagonal: a diagonal covariance only, memory and time linear in the parameter count (for an "
        "MLP policy; the full one grows with its square)",
    )

    def __post_init__(self):
        if self.population is not None:
            require(self.population >= 2, "population", self.population, "an integer >= 2")
        require(self.sigma0 > 0, "sigma0", self.sigma0, "> 0")
        require(self.mean_lr > 0, "mean_lr", self.mean_lr, "> 0")
        require(self.weight_decay >= 0, "weight_decay", self.weight_decay, ">= 0")


class _SeededRandn:
    """pycma's `randn` option: normal draws from a Generator that the strategy resets every ask."""

    def __init__(self):
        self.rng = np.random.Generator(np.random.PCG64(0))

    def __call__(self, *shape):
        return self.rng.standard_normal(shape)


class CMAES(Strategy):
    name = "cmaes"

    def __init__(self, config, param_shape, run_seed, table, initial=None):
        super().__init__(config, param_shape, run_seed, table, initial)
        self._randn = _SeededRandn()
        options = {
            "CMA_cmean": config.mean_lr,
            "randn": self._randn,
            "seed": math.nan,  # NOTE: keeps pycma from seeding numpy's global RNG
            "verbose": -9,
            "verb_disp": 0,
            "verb_log": 0,
            "verb_filenameprefix": "",
            # The trainer decides when to stop; pycma's own termination criteria are switched off.
            "tolfun": 0,
            "tolfunhist": 0,
            "tolx": 0,
            "tolstagnation": math.inf,
            "tolflatfitness": math.inf,
            "maxiter": math.inf,
            "maxfevals": math.inf,
        }
        if config.population is not None:
            options["popsize"] = config.population
        if config.diagonal:
            options["CMA_diagonal"] = True
        import cma  # (here, not at the top: it imports matplotlib.pyplot, most of a second a process)

        self.es = cma.CMAEvolutionStrategy(self._mean.ravel().copy(), config.sigma0, options)

    @property
    def mean(self) -> np.ndarray:
        return np.asarray(self.es.mean, dtype=np.float64).reshape(self.param_shape)

    def rollout_needs(self) -> RolloutNeeds:
        # sigma 0: candidates carry their parameters; there is no noise-table perturbation
        return RolloutNeeds(reward_shift=self.config.reward_shift, normalize_obs=self.config.normalize_obs)

    def ask(self, iteration: int) -> list[Candidate]:
        self._randn.rng = self.ask_rng(iteration)
        return [Candidate(params=np.asarray(x, dtype=np.float64)) for x in self.es.ask()]

    def _update(self, iteration, candidates, fitness, valid) -> dict:
        solutions = [c.params for c in candidates]
        penalty = self.config.weight_decay * np.array([float(x @ x) for x in solutions])
        loss = -(fitness - penalty)
        if not valid.any():
            return {"cma_sigma": float(self.es.sigma)}
        # NOTE: a skipped (non-finite) candidate is ranked worst; pycma needs a value for every one.
        worst = float(np.max(loss[valid]))
        loss = np.where(valid, loss, worst + 1.0 + abs(worst))
        self.es.tell(solutions, loss.tolist())
        return {"cma_sigma": float(self.es.sigma)}

    def state_dict(self) -> dict[str, Any]:
        return {"es": self.es}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.es = state["es"]
        self._randn = self.es.opts["randn"]
