"""``python -m czo.demo --out DIR`` (``make demo``): the whole pipeline on generated shapes.

1. generate a near-isometric collection with exact ground truth
   (:mod:`czo.datasets.synthetic`) and write it as a dataset folder ``DIR/data``;
2. build a sparse network (each shape linked to 2-4 others, both ways) of noisy initial maps,
   a quarter of them badly wrong (a rotation of the surface about its long axis), and write
   them as map files ``DIR/data/init_maps/{source}_{target}.map``;
3. refine it with ZoomOut (each edge alone) and CZO-iso, through the functions that
   ``czo sync`` runs (:func:`czo.io.folders.read_map_folder`, :func:`czo.methods.refine`, ...);
4. print the mean geodesic error against the ground truth and the bijectivity of the
   initial, ZoomOut and CZO-iso maps, write ``DIR/result.npz`` (CZO-iso) and
   ``DIR/demo.png`` (colour transfer along a badly initialised edge).

About a minute on two cores.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from czo.cli.common import progress_bar
from czo.datasets.described import load_dataset
from czo.datasets.synthetic import SyntheticCollection, make_collection, write_collection
from czo.evaluation.evaluate import GroundTruth, evaluate
from czo.evaluation.summary import network_consistency
from czo.geometry.shape import prepare_shapes
from czo.io.folders import find_meshes, load_meshes, read_map_folder, write_map_folder
from czo.io.results import ResultMeta, save_result
from czo.maps.network import MapNetwork
from czo.maps.result import InputMaps, MapResult
from czo.methods import refine
from czo.sync.zoomout import dimension_schedule
from czo.viz.colors import vertex_colors
from czo.viz.plot import render_meshes

__all__ = ["demo_network", "run_demo", "main"]

SCHEDULE = (10, 100, 5)  # k_init 10: on this collection 20 let the bad edges pull CZO off
N_SAMPLES = 1000


def demo_network(
    coll: SyntheticCollection, bad_fraction: float = 0.25, seed: int = 0
) -> tuple[dict[tuple[int, int], np.ndarray], set[tuple[int, int]]]:
    """Sparse noisy network: a ring plus chords between even shapes, both directions.

    Returns
    -------
    maps : ``{(i, j): p2p_ij}``, int64 ``(n_i,)`` maps ``S_i -> S_j``: ``noisy_map`` (noise
        0.05) on most edges, ``rotated_map`` (1.2 rad) on ``bad_fraction`` of them.
    bad : the badly wrong edges; no shape has all its edges bad.
    """
    n = len(coll.meshes)
    pairs = {tuple(sorted((i, (i + 1) % n))) for i in range(n)}
    pairs |= {tuple(sorted((i, (i + 2) % n))) for i in range(0, n, 2)}
    edges = [(i, j) for a, b in sorted(pairs) for i, j in ((a, b), (b, a))]
    rng = np.random.default_rng(seed)
    n_bad = int(np.ceil(bad_fraction * len(edges)))
    while True:  # redraw until every shape keeps a good edge in each direction
        bad = {edges[t] for t in rng.permutation(len(edges))[:n_bad]}
        if all(any(e not in bad for e in edges if e[0] == s) for s in range(n)) and all(
            any(e not in bad for e in edges if e[1] == s) for s in range(n)
        ):
            break
    maps = {
        e: coll.rotated_map(*e, 1.2) if e in bad else coll.noisy_map(*e, 0.05, rng) for e in edges
    }
    return maps, bad


def run_demo(
    out: str | Path,
    *,
    n_shapes: int = 8,
    n_vertices: int = 3000,
    seed: int = 0,
    quiet: bool = False,
) -> dict[str, dict[str, float]]:
    """Run the demo into folder ``out``; returns ``{row: {"error", "bad", "bijectivity"}}``.

    ``quiet`` hides the progress bars; the table and the file list are always printed.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    print(f"generating {n_shapes} shapes of about {n_vertices} vertices ...")
    data = out / "data"
    if data.exists():
        if not (data / "dataset.toml").is_file():
            raise FileExistsError(f"{data} exists and is not a demo dataset; choose another --out")
        shutil.rmtree(data)  # a previous demo's: start afresh so that no stale file is read
    coll = make_collection(n_shapes, n_vertices, seed=seed)
    write_collection(coll, data)
    maps, bad = demo_network(coll, seed=seed)
    write_map_folder(data / "init_maps", maps.items(), coll.names)
    with open(data / "dataset.toml", "a", encoding="utf-8") as fh:
        fh.write('[init_maps.demo]\nfiles = "init_maps/{source}_{target}.map"\nbase = 0\n')

    # From here on exactly what `czo sync` does with these files.
    paths = find_meshes(data / "meshes")
    meshes = load_meshes(paths)
    names = [m.name for m in meshes]
    network = MapNetwork.from_shapes(meshes, read_map_folder(data / "init_maps", meshes, 0))
    shapes = prepare_shapes(
        meshes, SCHEDULE[1], n_samples=N_SAMPLES, progress=progress_bar("bases", n_shapes, quiet)
    )
    print(f"network: {len(network.edges)} directed edges, {len(bad)} of them badly wrong")
    outputs: dict[str, MapResult] = {"initial maps": InputMaps.from_network(network)}
    for label, method in (("ZoomOut", "zoomout"), ("CZO-iso", "czo-iso")):
        t0 = time.perf_counter()
        bar = progress_bar(method, len(dimension_schedule(*SCHEDULE)), quiet)
        outputs[label] = refine(method, shapes, network, SCHEDULE, progress=bar)
        print(f"{label}: {time.perf_counter() - t0:.1f} s")

    ds = load_dataset(data)
    # Every ground-truth point on every edge; bijectivity on every vertex.
    evals = evaluate(
        outputs, meshes, network.edges, GroundTruth.from_dataset(ds, names), bijectivity=False
    )
    quality = network_consistency(outputs, meshes, network.edges, max_vertices=None)
    table: dict[str, dict[str, float]] = {}
    per_edge: dict[str, dict[tuple[int, int], float]] = {}
    for label, ev in evals.items():
        errs = {e: err.mean() for e, err in ev.errors}
        per_edge[label] = errs
        table[label] = {
            "error": float(np.mean([errs[e] for e in network.edges])),
            "bad": float(np.mean([errs[e] for e in bad])),
            "bijectivity": quality[label]["bijectivity"],
        }

    meta = ResultMeta.from_meshes(
        meshes,
        paths,
        network.edges,
        method="czo-iso",
        info={
            "demo": True,
            "k_init": SCHEDULE[0],
            "k_final": SCHEDULE[1],
            "step": SCHEDULE[2],
            "samples": N_SAMPLES,
            "laplacian": "cotan",
            "init": "maps",
            "maps": str((data / "init_maps").resolve()),
            "map_base": 0,
        },
    )
    result_path = save_result(outputs["CZO-iso"], out / "result.npz", meta)

    # The bad edge i -> j CZO-iso repairs most: j coloured, i painted through each map.
    i, j = max(bad, key=lambda e: per_edge["initial maps"][e] - per_edge["CZO-iso"][e])
    colors_j = vertex_colors(meshes[j])
    shown = ("initial maps", "ZoomOut", "CZO-iso")
    png = render_meshes(
        [meshes[i]] * 3 + [meshes[j]],
        [colors_j[outputs[k].p2p(i, j)] for k in shown] + [colors_j],
        out / "demo.png",
        titles=[f"{names[i]} -> {names[j]}: {k}" for k in shown] + [f"{names[j]} (colours)"],
    )

    print("")
    print(f"on the {len(network.edges)} edges, unit-area shapes:")
    print(f"{'':14s}{'mean geodesic error vs truth':^24s}{'bijectivity':>13s}")
    print(f"{'':14s}{'all edges':>11s}{'bad edges':>11s}{'(Euclidean)':>15s}")
    for label, row in table.items():
        print(f"{label:14s}{row['error']:11.4f}{row['bad']:11.4f}{row['bijectivity']:15.4f}")
    print("")
    print(f"wrote {data}  (meshes, ground truth, initial maps, dataset.toml)")
    print(f"wrote {result_path}  (CZO-iso result: czo export / show / add)")
    print(f"wrote {png}  ({names[i]} -> {names[j]}, a badly initialised edge)")
    print(f"total {time.perf_counter() - t_start:.0f} s.  Same with the command line:")
    print(
        f"  czo sync {data / 'meshes'} --maps {data / 'init_maps'} --map-base 0 "
        f"--k {SCHEDULE[0]}:{SCHEDULE[1]}:{SCHEDULE[2]} --out r.npz"
    )
    print(f"  czo show r.npz --curves --gt {data} --png curves.png")
    return table


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m czo.demo", description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="demo_out", help="output folder (demo_out)")
    parser.add_argument("--shapes", type=int, default=8, help="number of shapes (8)")
    parser.add_argument("--vertices", type=int, default=3000, help="vertices per shape (3000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quiet", "-q", action="store_true")
    args = parser.parse_args(argv)
    try:
        run_demo(
            args.out,
            n_shapes=args.shapes,
            n_vertices=args.vertices,
            seed=args.seed,
            quiet=args.quiet,
        )
    except (FileExistsError, ValueError) as exc:
        print(f"czo.demo: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
