"""Ask/tell black-box maximisers: random search, GP-UCB BO, TuRBO-1 and ViPTL's warm-started searches."""

from viptl.optimizers.base import Optimizer
from viptl.optimizers.bo import BayesianOptimizer
from viptl.optimizers.random_search import RandomSearch
from viptl.optimizers.seeded_turbo import SeededTuRBO
from viptl.optimizers.turbo import TuRBO
from viptl.optimizers.viptl import ViPTLOptimizer
from viptl.optimizers.viptl_paper import ViPTLPaperOptimizer

__all__ = [
    "BayesianOptimizer", "Optimizer", "RandomSearch", "SeededTuRBO", "TuRBO", "ViPTLOptimizer", "ViPTLPaperOptimizer",
]
