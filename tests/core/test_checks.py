"""The shared argument checks: what they accept, what they refuse and how they say it."""

import math

import numpy as np
import pytest

from viptl.core.checks import integer, optional_integer, positive, real


def test_integer_accepts_integers_and_0d_integer_arrays():
    assert integer("n", 3) == 3 and integer("n", np.int64(4), 1) == 4 and integer("n", np.array(5)) == 5
    assert optional_integer("n", None, 1) is None and optional_integer("n", 2, 1) == 2


@pytest.mark.parametrize("value", [True, 2.0, 2.5, "3", None, np.array([1, 2])])
def test_integer_refuses_what_is_not_an_integer(value):
    with pytest.raises(ValueError, match="n must be an integer"):
        integer("n", value)


def test_integer_names_the_bound():
    with pytest.raises(ValueError, match=r"n_basis must be >= 2, got 1"):
        integer("n_basis", 1, 2)


def test_real_and_positive():
    assert real("x", 3) == 3.0 and real("x", -1.5, -2.0) == -1.5 and positive("x", 1e-9) == 1e-9
    assert real("x", 0.0, 0.0) == 0.0
    with pytest.raises(ValueError, match="x must be > 0, got 0"):
        positive("x", 0.0)
    with pytest.raises(ValueError, match="x must be >= 1, got 0.5"):
        real("x", 0.5, 1.0)
    for bad, message in (
        (math.nan, "finite"),
        (math.inf, "finite"),
        (True, "a number"),
        ("abc", "a number"),
        (None, "a number"),
    ):
        with pytest.raises(ValueError, match=f"x must be {message}"):
            real("x", bad)
