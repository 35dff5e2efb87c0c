"""Ask/tell black-box maximisers: random search, GP-UCB BO, TuRBO-1 and ViPTL's warm-started BO."""

from viptl.optimizers.base import Optimizer
from viptl.optimizers.bo import BayesianOptimizer
from viptl.optimizers.random_search import RandomSearch
from viptl.optimizers.turbo import TuRBO
from viptl.optimizers.viptl import ViPTLOptimizer

__all__ = ["BayesianOptimizer", "Optimizer", "RandomSearch", "TuRBO", "ViPTLOptimizer"]
