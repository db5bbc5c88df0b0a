"""The shared parameter checks: conversions, bounds and messages."""

import numpy as np
import pytest

from sim.validation import check_int, check_number, check_weight_matrix


def test_conversions():
    assert check_int("n", np.int64(3), 1) == 3 and isinstance(check_int("n", 3, 1), int)
    assert check_number("x", np.float32(2.5)) == 2.5
    assert check_number("x", 0.0, 0.0) == 0.0
    np.testing.assert_array_equal(check_weight_matrix("Q", [1.0, 2.0]), np.diag([1.0, 2.0]))
    np.testing.assert_array_equal(
        check_weight_matrix("Q", [0.0, 2.0], definite=False), np.diag([0.0, 2.0])
    )


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: check_int("n", True, 0), "n must be an int >= 0, got True"),
        (lambda: check_int("n", 2.0, 0), r"n must be an int >= 0, got 2\.0"),
        (lambda: check_int("n", 0, 1), "n must be an int >= 1, got 0"),
        (lambda: check_number("x", float("nan")), "x must be a finite number, got nan"),
        (lambda: check_number("x", None), "x must be a finite number, got None"),
        (lambda: check_number("x", "2.5"), "x must be a finite number, got '2.5'"),
        (lambda: check_number("x", float("inf")), "x must be a finite number, got inf"),
        (lambda: check_int("n", 5, 0, 3), r"n must be an int in \[0, 3\], got 5"),
        (lambda: check_number("x", True), "x must be a finite number, got True"),
        (
            lambda: check_number("x", 0.0, 0.0, low_open=True),
            "x must be a finite number > 0, got 0.0",
        ),
        (lambda: check_number("x", 2, None, 1), "x must be a finite number <= 1, got 2"),
        (
            lambda: check_number("x", 1, 0, 1, high_open=True),
            r"x must be a finite number in \[0, 1\), got 1",
        ),
        (
            lambda: check_number("x", 0, 0, 1, low_open=True),
            r"x must be a finite number in \(0, 1\], got 0",
        ),
        (
            lambda: check_weight_matrix("Q", np.eye(3)),
            r"Q must be a \(2, 2\) matrix or \(2,\) diagonal, got shape \(3, 3\)",
        ),
        (
            lambda: check_weight_matrix("Q", "big"),
            r"Q must be a \(2, 2\) matrix or \(2,\) diagonal, got 'big'",
        ),
        (lambda: check_weight_matrix("Q", [np.inf, 1.0]), "Q must be finite"),
        (lambda: check_weight_matrix("Q", [[1, 1], [0, 1]]), "Q must be symmetric"),
        (lambda: check_weight_matrix("Q", [0.0, 1.0]), "Q must be positive definite"),
        (
            lambda: check_weight_matrix("Q", [-1.0, 1.0], definite=False),
            "Q must be positive semi-definite",
        ),
    ],
)
def test_errors_name_parameter_and_value(call, match):
    with pytest.raises(ValueError, match=match):
        call()
