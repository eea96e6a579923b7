"""The shared index-array check: one error type, messages that name the array."""

from __future__ import annotations

import numpy as np
import pytest

from czo.errors import MapError
from czo.validation import check_indices


def test_valid_indices_come_back_as_int64_without_a_copy():
    ids = np.array([0, 4, 2], dtype=np.int64)
    assert check_indices(ids, 5, "ids") is ids
    out = check_indices([1, 0], 2, "ids", length=2)
    assert out.dtype == np.int64 and out.tolist() == [1, 0]
    # No range check without n; an empty array of any dtype is a valid empty index array.
    assert check_indices(np.array([7, -1]), None, "ids").tolist() == [7, -1]
    assert check_indices(np.array([], dtype=float), 3, "ids").dtype == np.int64


@pytest.mark.parametrize(
    "ids, kwargs, message",
    [
        (np.zeros((2, 2), int), {}, r"map a -> b: expected a 1-D index array, got shape \(2, 2\)"),
        (np.array([0.0, 1.0]), {}, "map a -> b: expected integer indices, got dtype float64"),
        (
            np.array([0, 1]),
            {"length": 3, "length_of": "one per vertex of a"},
            r"map a -> b: has 2 entries, expected 3 \(one per vertex of a\)",
        ),
        (np.array([0, 5]), {}, r"map a -> b: values out of range \[0, 4\] \(min 0, max 5\)"),
        (np.array([-1, 2]), {}, r"map a -> b: values out of range \[0, 4\] \(min -1, max 2\)"),
    ],
)
def test_each_problem_is_a_map_error_naming_the_array(ids, kwargs, message):
    with pytest.raises(MapError, match=message):
        check_indices(ids, 5, "map a -> b", **kwargs)
