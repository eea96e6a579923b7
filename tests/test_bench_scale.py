"""``bench/bench_scale.py``: the memory of a run with its worker processes, and its table of
the latent step per iteration."""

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


def test_the_latent_step_of_every_iteration_is_kept_and_tabled():
    from czo.sync.result import IterationRecord

    history = [
        IterationRecord(k, {}, {"cclb": s}, its)
        for k, s, its in ((20, 1.0, 9), (25, 2.5, 7), (30, 4.0, 8), (30, 3.0, 5), (30, 2.0, 6))
    ]
    per_iteration = bench_scale._latent_per_iteration(history)
    assert per_iteration == [[20, 1.0], [25, 2.5], [30, 4.0], [30, 3.0], [30, 2.0]]
    iterations = bench_scale._latent_iterations(history)
    assert iterations == [9, 7, 8, 5, 6]
    assert bench_scale._latent_per_k(history) == {20: 1.0, 25: 2.5, 30: 9.0}
    run = {
        "n_shapes": 10,
        "n_vertices": 2000,
        "n_edges": 60,
        "seconds": dict.fromkeys(("bases", "encode", "voting", "latent", "nn", "total"), 1.0),
        "peak_rss_gb": 1.0,
        "error_initial": 0.05,
        "error": 0.01,
    }
    # A record from before the key existed gets no row of its own.
    # A record from session 19 (seconds, no iteration counts) gets a dash for them.
    seconds_only = {**run, "latent_per_iteration": per_iteration}
    runs = [run, seconds_only, {**seconds_only, "latent_iterations": iterations}]
    table = bench_scale.format_tables({"runs": runs, "latent_only": []}, 2)
    rows = [line for line in table.splitlines() if line.startswith("| 10 | 5 |")]
    assert rows == [
        "| 10 | 5 | 2.5 | 4.0 (30) | 4.0, 3.0, 2.0 | – |",
        "| 10 | 5 | 2.5 | 4.0 (30) | 4.0, 3.0, 2.0 | 35; 8, 5, 6 |",
    ]
