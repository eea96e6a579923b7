"""``bench/bench_scale.py``'s memory of a run with its worker processes."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "bench" / "bench_scale.py"
_spec = importlib.util.spec_from_file_location("bench_scale", _PATH)
bench_scale = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_scale)

# A parent that starts a child, which holds 300 MB written (resident) until stdin closes.
_TREE = """
import subprocess, sys
child = subprocess.Popen([sys.executable, "-c", '''
import sys
import numpy as np
a = np.ones(300 * 2**20 // 8)
print("ready", flush=True)
sys.stdin.read()
'''], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
print(child.stdout.readline().strip(), flush=True)
sys.stdin.read()
child.stdin.close()
child.wait()
"""


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_tree_memory_counts_the_workers_of_a_process():
    parent = subprocess.Popen(
        [sys.executable, "-c", _TREE], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert parent.stdout.readline().strip() == "ready"
        tree = bench_scale._tree_rss_bytes(parent.pid)
    finally:
        parent.stdin.close()
        parent.wait(timeout=60)
    # The parent's interpreter holds far less than 300 MB: the grandchild's array is counted.
    assert tree > 300 * 2**20
    assert bench_scale._tree_rss_bytes(parent.pid) == 0  # ended: nothing left to count
