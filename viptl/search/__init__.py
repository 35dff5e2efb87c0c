"""Generic ask/tell maximisers over a box: random search, GP-UCB BO, TuRBO-1 and its candidate-seeded trust region."""
