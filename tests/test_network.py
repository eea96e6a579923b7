import numpy as np
import pytest

from czo.errors import NetworkError
from czo.maps.network import MapNetwork
from czo.maps.topology import component_labels


def net(maps, n=3, sizes=(4, 5, 6)):
    return MapNetwork([f"s{i}" for i in range(n)], list(sizes[:n]), maps)


def test_valid_network_and_edges():
    m = net({(0, 1): np.zeros(4, int), (1, 2): np.ones(5, int)})
    assert m.edges == [(0, 1), (1, 2)]
    assert m.maps[(0, 1)].dtype == np.int64


@pytest.mark.parametrize(
    "maps, message",
    [
        ({(0, 1): np.zeros(3, int), (1, 2): np.zeros(5, int)}, r"s0 -> s1.*has 3 entries"),
        ({(0, 1): np.full(4, 5), (1, 2): np.zeros(5, int)}, r"s0 -> s1.*out of range"),
        ({(0, 0): np.zeros(4, int), (1, 2): np.zeros(5, int)}, "self-loop on shape s0"),
        ({(0, 7): np.zeros(4, int)}, "unknown shape"),
        ({(0, 1): np.zeros(4, int)}, "not connected.*s2"),
        ({}, "no maps"),
    ],
)
def test_bad_networks_name_the_edge(maps, message):
    with pytest.raises(NetworkError, match=message):
        net(maps)


def test_from_shapes_by_name_and_components():
    class S:
        def __init__(self, name, n):
            self.name, self.n_vertices = name, n

    shapes = [S("a", 3), S("b", 4)]
    m = MapNetwork.from_shapes(shapes, {("a", "b"): np.zeros(3, int)})
    assert m.edges == [(0, 1)]
    with pytest.raises(NetworkError, match="unknown shape 'c'"):
        MapNetwork.from_shapes(shapes, {("a", "c"): np.zeros(3, int)})
    maps = {("a", "b"): np.zeros(3, int), ("b", "a"): np.zeros(4, int)}
    trusting = MapNetwork.from_shapes(shapes, maps, trusted=[("b", "a")])
    assert trusting.trusted == frozenset({(1, 0)}) and m.trusted == frozenset()
    with pytest.raises(NetworkError, match=r"trusted edge \(0, 1\) has no map"):
        MapNetwork.from_shapes(shapes, {("b", "a"): np.zeros(4, int)}, trusted=[(0, 1)])
    labels = component_labels(4, [(0, 1), (3, 2)])
    assert labels[0] == labels[1] != labels[2] == labels[3]
