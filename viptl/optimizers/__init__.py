"""Ask/tell black-box maximisers: random search and GP-UCB Bayesian optimisation."""

from viptl.optimizers.base import Optimizer
from viptl.optimizers.bo import BayesianOptimizer
from viptl.optimizers.random_search import RandomSearch

__all__ = ["BayesianOptimizer", "Optimizer", "RandomSearch"]
