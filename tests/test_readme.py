"""The README's Python example runs and does what it says."""

import re
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # end to end: the README example on a generated collection


def test_readme_example_runs_and_maps_any_pair():
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    coll, p2p_05 = scope["coll"], scope["p2p_05"]
    assert p2p_05.shape == (coll.meshes[0].n_vertices,)
    # Shapes 0 and 5 share no edge; the synchronised map still lands near the truth.
    v = coll.meshes[5].vertices
    err = np.linalg.norm(v[p2p_05] - v[coll.ground_truth(0, 5)], axis=1).mean()
    assert err < 0.03
