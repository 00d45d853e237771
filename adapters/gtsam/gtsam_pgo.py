#!/usr/bin/env python3
"""GTSAM pose-graph optimization of a planar g2o file, for pgo-bench's external-solver columns.

    gtsam_pgo.py [--init lago|FILE] [--method lm|gn] [--max-iterations K] INPUT OUTPUT

Reads INPUT (g2o VERTEX_SE2 / EDGE_SE2 with the full 3x3 information, or edge-only), builds a
NonlinearFactorGraph of BetweenFactorPose2 with noiseModel.Gaussian.Information (GTSAM's model of a
g2o edge), anchors the first vertex (the smallest id, or the first FIX) with a tight prior at its
initial pose, and optimizes with Levenberg-Marquardt (default parameters) or Gauss-Newton from

- `--init lago`: GTSAM's LAGO. LAGO accepts only diagonal noise models, so it runs on a proxy graph
  with noiseModel.Diagonal.Variances(diag(inverse(information))) (the marginal variances; the
  cross-covariances are dropped); the optimization then uses the full information.
- `--init FILE`: the poses of a g2o file (pgo-bench passes its chordal initialization).

Writes OUTPUT (VERTEX_SE2 of every vertex, then the input's edges) and prints one JSON line:
solver, init, iterations, time_s (the optimization), lago_time_s, error (GTSAM's objective,
1/2 sum of squared whitened errors, prior included).
"""

import argparse
import json
import sys
import time

import gtsam
import numpy as np


def fail(msg):
    print(f"gtsam_pgo.py: {msg}", file=sys.stderr)
    sys.exit(2)


def read_g2o(path):
    """(ids, poses by id, edges (i, j, pose, information), fixed ids)."""
    poses, edges, fixed = {}, [], []
    with open(path, encoding="utf-8-sig") as f:
        for lineno, line in enumerate(f, 1):
            t = line.split("#", 1)[0].split()
            if not t:
                continue
            try:
                if t[0] in ("VERTEX_SE2", "VERTEX2"):
                    poses[int(t[1])] = gtsam.Pose2(float(t[2]), float(t[3]), float(t[4]))
                elif t[0] in ("EDGE_SE2", "EDGE2"):
                    i, j = int(t[1]), int(t[2])
                    v = [float(x) for x in t[3:12]]
                    if t[0] == "EDGE2":  # TORO: xx xy yy tt xt yt
                        i11, i12, i22, i33, i13, i23 = v[3:9]
                    else:
                        i11, i12, i13, i22, i23, i33 = v[3:9]
                    info = np.array([[i11, i12, i13], [i12, i22, i23], [i13, i23, i33]])
                    edges.append((i, j, gtsam.Pose2(v[0], v[1], v[2]), info))
                elif t[0] == "FIX":
                    fixed.extend(int(x) for x in t[1:])
            except (IndexError, ValueError) as e:
                fail(f"{path}:{lineno}: {e}")
    ids = sorted(poses) if poses else sorted({k for e in edges for k in e[:2]})
    return ids, poses, edges, fixed


def write_g2o(path, ids, values, key, edges):
    with open(path, "w", encoding="utf-8") as f:
        for v in ids:
            p = values.atPose2(key[v])
            f.write(f"VERTEX_SE2 {v} {p.x()!r} {p.y()!r} {p.theta()!r}\n")
        for i, j, z, m in edges:
            info = " ".join(repr(float(m[r, c])) for r, c in [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)])
            f.write(f"EDGE_SE2 {i} {j} {z.x()!r} {z.y()!r} {z.theta()!r} {info}\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--init", default="lago", help="lago, or a g2o file of initial poses")
    ap.add_argument("--method", choices=["lm", "gn"], default="lm")
    ap.add_argument("--max-iterations", type=int, default=100)
    ap.add_argument("input")
    ap.add_argument("output")
    a = ap.parse_args()

    ids, file_poses, edges, fixed = read_g2o(a.input)
    if not edges:
        fail(f"{a.input}: no edges")
    key = {v: k for k, v in enumerate(ids)}
    anchor = fixed[0] if fixed and fixed[0] in key else ids[0]

    graph = gtsam.NonlinearFactorGraph()
    for i, j, z, info in edges:
        graph.add(gtsam.BetweenFactorPose2(key[i], key[j], z, gtsam.noiseModel.Gaussian.Information(info)))

    lago_s = 0.0
    if a.init == "lago":
        proxy = gtsam.NonlinearFactorGraph()
        for i, j, z, info in edges:
            var = np.diag(np.linalg.inv(info))
            proxy.add(gtsam.BetweenFactorPose2(key[i], key[j], z, gtsam.noiseModel.Diagonal.Variances(var)))
        proxy.add(gtsam.PriorFactorPose2(key[anchor], gtsam.Pose2(), gtsam.noiseModel.Diagonal.Sigmas(np.full(3, 1e-6))))
        t = time.perf_counter()
        initial = gtsam.lago.initialize(proxy)
        lago_s = time.perf_counter() - t
    else:
        _, init_poses, _, _ = read_g2o(a.init)
        missing = [v for v in ids if v not in init_poses]
        if missing:
            fail(f"{a.init}: no pose for vertex {missing[0]}")
        initial = gtsam.Values()
        for v in ids:
            initial.insert(key[v], init_poses[v])
    anchor_pose = initial.atPose2(key[anchor])
    graph.add(gtsam.PriorFactorPose2(key[anchor], anchor_pose, gtsam.noiseModel.Diagonal.Sigmas(np.full(3, 1e-6))))

    t = time.perf_counter()
    if a.method == "lm":
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(a.max_iterations)
        opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
    else:
        params = gtsam.GaussNewtonParams()
        params.setMaxIterations(a.max_iterations)
        opt = gtsam.GaussNewtonOptimizer(graph, initial, params)
    result = opt.optimize()
    solve_s = time.perf_counter() - t
    write_g2o(a.output, ids, result, key, edges)
    iterations = opt.iterations()
    print(json.dumps({
        "solver": f"gtsam-{a.method}",
        "init": "lago" if a.init == "lago" else "file",
        "iterations": iterations,
        "time_s": solve_s,
        "lago_time_s": lago_s,
        "error": graph.error(result),
        "stop": "max_iterations" if iterations >= a.max_iterations else "converged",
    }))


if __name__ == "__main__":
    main()
