"""pyFM 1.3.1's side of ``make bench-peers``, run by ``bench/peers.py`` in pyFM's own environment.

Reads the inputs that ``bench/peers.py`` wrote (czo's eigenbases, farthest-point samples and
initial maps, one ``.npz``), runs pyFM on them and writes its maps and timings.  It imports
numpy, scipy and pyFM only: czo is not installed in pyFM's environment, and pyFM is never a
dependency of czo.

Modes:

* ``network``: ``pyFM.FMN.FMN`` (isometric, icsm weights, CCLB of ``0.9 M``).  The initial
  functional maps are Eq. (1) of the given point-wise maps with the mass matrix at
  ``k_init``; ``zoomout_refine(nit, step, subsample=czo's samples)`` takes them to
  ``k_final`` (its last iteration on every vertex, as pyFM does), then one more CCLB at
  ``k_final`` and ``compute_p2p(complete=True)`` give the dense output maps, so that both
  tools' output maps come from the latent basis at ``k_final``.  Writes each shape's dense
  embedding ``Phi_i[:, :k_final] CCLB_i`` ``(n_i, m)`` and pyFM's own map of every edge.
* ``zoomout``: ``pyFM.refine.zoomout.mesh_zoomout_refine_p2p`` on every given edge, one after
  the other, on czo's samples; writes the dense refined map of every edge.

pyFM's meshes are small node objects with the attributes its code reads (``eigenvectors``
``(n, K)``, ``eigenvalues`` ``(K,)``, ``A`` the sparse diagonal mass matrix ``(n, n)``), holding
czo's bases: both tools run on identical bases by construction.

Usage (the thread count is set by the caller's ``OMP/MKL/OPENBLAS_NUM_THREADS``)::

    PYFM_PYTHON bench/peers_pyfm.py network INPUTS.npz OUT.npz
"""

from __future__ import annotations

import argparse
import contextlib
import io
import time

import numpy as np
import scipy.sparse as sp


class Node:
    """What pyFM's FMN and ZoomOut read from a ``TriMesh``: one shape's eigenbasis.

    Attributes
    ----------
    eigenvectors : (n_vertices, K) M-orthonormal eigenvectors.
    eigenvalues : (K,) ascending eigenvalues.
    A : (n_vertices, n_vertices) sparse diagonal lumped mass matrix.
    """

    def __init__(self, evecs: np.ndarray, evals: np.ndarray, mass: np.ndarray) -> None:
        self.eigenvectors = evecs
        self.eigenvalues = evals
        self.A = sp.diags(mass, format="csr")


def load_inputs(path: str) -> dict:
    """The arrays of ``bench/peers.py``'s inputs file, per shape and per edge."""
    z = np.load(path)
    n = int(z["n_shapes"])
    edges = [tuple(int(v) for v in e) for e in z["edges"]]
    offsets = z["map_offsets"]
    return {
        "nodes": [Node(z[f"evecs_{t}"], z[f"evals_{t}"], z[f"mass_{t}"]) for t in range(n)],
        "samples": np.stack([z[f"samples_{t}"] for t in range(n)]),
        "edges": edges,
        "maps": {e: z["maps"][offsets[t] : offsets[t + 1]] for t, e in enumerate(edges)},
        "k_init": int(z["k_init"]),
        "k_final": int(z["k_final"]),
        "step": int(z["step"]),
    }


def run_network(inp: dict) -> dict:
    """FMN-iso from the given maps to dense maps at ``k_final``; timings and outputs."""
    from pyFM import spectral
    from pyFM.FMN import FMN

    nodes, k0, kf, step = inp["nodes"], inp["k_init"], inp["k_final"], inp["step"]
    nit = (kf - k0) // step
    m = int(0.9 * kf)
    t0, c0 = time.perf_counter(), time.process_time()
    # pyFM's key (j, i) holds FM_ji (functions of S_j to S_i), encoded from T_ij : S_i -> S_j.
    fmaps = {
        (j, i): spectral.p2p_to_FM(
            p2p, nodes[j].eigenvectors[:, :k0], nodes[i].eigenvectors[:, :k0], A2=nodes[i].A
        )
        for (i, j), p2p in inp["maps"].items()
    }
    with contextlib.redirect_stdout(io.StringIO()):  # FMN prints the number of edges
        fmn = FMN(nodes, maps_dict=fmaps)
    fmn.zoomout_refine(
        nit=nit,
        step=step,
        subsample=inp["samples"],
        isometric=True,
        weight_type="icsm",
        M_init=k0,
        cclb_ratio=0.9,
    )
    t_refine = time.perf_counter() - t0
    # One more iteration's CCLB at k_final and the dense maps from it (zoomout_iteration
    # without its last compute_maps).
    fmn.set_isometries(M=kf)
    fmn.set_weights(weight_type="icsm")
    fmn.compute_W(M=kf)
    fmn.compute_CLB()
    fmn.compute_CCLB(m, verbose=False)
    fmn.compute_p2p(complete=True)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    out = {
        "wall_s": wall,
        "cpu_s": cpu,
        "refine_wall_s": t_refine,
        "final_wall_s": wall - t_refine,
    }
    for t in range(len(nodes)):
        out[f"emb_{t}"] = fmn.get_LB(t, complete=True)
        out[f"cclb_{t}"] = fmn.CCLB[t]
    # pyFM's p2p[(j, i)] is T_ij, of length n_i.
    out["maps"] = np.concatenate([fmn.p2p[(j, i)] for i, j in inp["edges"]]).astype(np.int64)
    return out


def run_zoomout(inp: dict) -> dict:
    """pyFM's ZoomOut from a point-wise map on every edge, one after the other."""
    from pyFM.refine.zoomout import mesh_zoomout_refine_p2p

    nodes, samples = inp["nodes"], inp["samples"]
    k0, kf, step = inp["k_init"], inp["k_final"], inp["step"]
    t0, c0 = time.perf_counter(), time.process_time()
    maps = []
    for i, j in inp["edges"]:
        # pyFM's mesh1 -> mesh2 functional map comes from p2p_21 : mesh2 -> mesh1, so the
        # domain S_i of T_ij is pyFM's mesh2.
        _, p2p_ij = mesh_zoomout_refine_p2p(
            inp["maps"][(i, j)],
            nodes[j],
            nodes[i],
            k0,
            nit=(kf - k0) // step,
            step=step,
            subsample=(samples[j], samples[i]),
            return_p2p=True,
        )
        maps.append(np.asarray(p2p_ij, dtype=np.int64))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"wall_s": wall, "cpu_s": cpu, "maps": np.concatenate(maps)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["network", "zoomout"])
    ap.add_argument("inputs")
    ap.add_argument("out")
    args = ap.parse_args(argv)
    inp = load_inputs(args.inputs)
    out = run_network(inp) if args.mode == "network" else run_zoomout(inp)
    from importlib.metadata import version

    out["version"] = np.array(version("pyfmaps"))
    np.savez(args.out, **out)


if __name__ == "__main__":
    main()
