"""Speed of every learner against an arithmetic floor, on memories of the real hole task
(docs/algorithms.md#sec-8.4).

1. The machine's rates, timed here: a square float64 matrix product on one BLAS thread (the
   learners' setting) in FLOP/s and np.exp over a large float64 array in exp/s.
2. At n = 3000, Q = 600, D = 30, d_c = 3 (a memory made by running the memory learner on the hole
   task for a few iterations): ``tell`` + ``ask`` per learner (medians of repeats, selection-free
   iterations), the held-out selection separately (``GlobalWeighting.select``, amortised over
   ``cv_every`` iterations), and the floor estimate from the FLOP and exp counts of
   docs/algorithms.md#sec-8.1 at the measured rates; for the memory learner also with cold duals
   (``dual_seed_stride=0``, no warm starts) and the speed-up of the warm starts; for the memory
   and hybrid learners also on ``THREADS`` query threads (``learner.query_threads``).
3. The dense-vs-truncated locality: the fraction of (query, sample) entries a truncation of the
   locality (or of the memory learner's fit weights) at T nats below the row maximum would keep,
   the mass it would drop, how many samples per query carry all but 1e-3 / 1e-6 of the mass, and
   the measured time of one local-dual evaluation in a gathered (Q, K) layout (K = the widest
   kept row, or a fixed k of nearest neighbours) against the dense (Q, n) one: the dense-vs-sparse
   speed-up that a truncated layout would give in numpy.
4. ``tell`` + ``ask`` at n = 3000, 10000, 30000 (initial hole memories, Q = 600) and the fitted
   exponent of t ~ n^a; the eager learner with its default GP at every n (the sparse GP,
   docs/algorithms.md#sec-5.13, scales; ``eager-m300`` keeps m = 300 inducing points at every n;
   the exact GP, ``eager-exact``, is skipped above n = 3000).

    nice -n 5 python benchmarks/speed.py            # everything (~5 min on 2 busy cores)
    nice -n 5 python benchmarks/speed.py --quick    # n = 3000 only, fewer repeats
    nice -n 5 python benchmarks/speed.py --scaling-only --learners eager   # part 4, eager only
    python benchmarks/speed.py --quick --csv results/speed.csv   # part 2 also as a CSV (results/)
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits
from timing import timed  # benchmarks/timing.py, beside this script

import npss
from npss.experiment.config import RunConfig, Schedule
from npss.experiment.trial import run_trial
from npss.fitting.local_fit import prepare_memory, regression_features
from npss.learners.memory import local_weights
from npss.numerics import EXP_FLOOR, blas_threads, flush_tiny
from npss.preprocessing import box_normalise, standardise_returns
from npss.samples import Samples
from npss.weighting.local_duals import _evaluate, _problem, closed_form_locality
from npss.weighting.locality import adaptive_locality

LEARNER_NAMES = ("memory", "hybrid", "creps", "eager", "eager-m300", "eager-exact")
#: Benchmark names that are a learner with config overrides: the eager learner with m = 300
#: inducing points whatever the residuals (its cost at fixed m), and with the exact GP.
VARIANTS = {"eager-m300": ("eager", {"gp_method": "sparse", "gp_inducing_points": 300,
                                     "gp_inducing_tolerance": 0.0}),
            "eager-exact": ("eager", {"gp_method": "exact"})}
Q, N_SCALING = 600, (3000, 10000, 30000)
#: ``learner.query_threads`` of the threaded memory and hybrid rows (the 2-core machine's cores).
THREADS = 2
#: Reference contexts at which the eager learner's exploration control predicts in every tell.
EAGER_REFERENCE = 500


def make(name: str, task, **options):
    """The learner of a benchmark name (a registered learner or a VARIANTS entry), with
    ``options`` overriding its config."""
    learner, overrides = VARIANTS.get(name, (name, {}))
    return npss.make_learner(learner, task, **{**overrides, **options})


def rates(repeats: int = 5) -> tuple[float, float]:
    """(FLOP/s of a 1500^3 float64 GEMM on one thread, exp/s of np.exp on 4e6 doubles),
    medians of ``repeats``."""
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(1500, 1500)), rng.normal(size=(1500, 1500))
    x = rng.normal(size=4_000_000)
    gemm, exps = [], []
    with threadpool_limits(1, user_api="blas"):
        for _ in range(repeats):
            t = time.perf_counter()
            a @ b
            gemm.append(time.perf_counter() - t)
            t = time.perf_counter()
            np.exp(x)
            exps.append(time.perf_counter() - t)
    return 2 * 1500**3 / float(np.median(gemm)), x.size / float(np.median(exps))


def hole_memory(n: int, iterations: int) -> Samples:
    """The memory after ``iterations`` memory-learner iterations of the hole task with n kept
    samples (iteration 0 draws n from the initial distribution)."""
    schedule = Schedule(initial=n, per_iteration=Q, keep=n, iterations=iterations,
                        eval_contexts=0, eval_every=1)
    config = RunConfig(task="hole", learner="memory", trials=1, schedule=schedule,
                       log_episodes=False, progress=False)
    for step in run_trial(config, 0):
        state = step.state["memory"]
    return Samples(**state)


def time_learner(name: str, task, memory: Samples, repeats: int, **options) -> dict[str, float]:
    """Median tell, ask and tell + ask of ``repeats`` selection-free iterations (one untimed
    warm-up tell runs the hybrid's and eager's first held-out selection), and per-query
    diagnostics of the last ask; ``options`` override the learner's config."""
    learner = make(name, task, **options)
    contexts = task.sample_contexts(Q, np.random.default_rng(1))
    learner.tell(memory)
    tells, asks = [], []
    for k in range(repeats):
        if hasattr(learner, "weighting"):  # keep the timed tells selection-free
            learner.weighting.iteration = 1
        t = time.perf_counter()
        told = learner.tell(memory)
        middle = time.perf_counter()
        proposals = learner.ask(contexts, np.random.default_rng(k))
        tells.append(middle - t)
        asks.append(time.perf_counter() - middle)
    tell, ask = float(np.median(tells)), float(np.median(asks))
    return {"tell": tell, "ask": ask, "total": tell + ask, **told, **proposals.diagnostics}


def time_selection(name: str, task, memory: Samples, repeats: int) -> float:
    """Median seconds of one held-out selection of the learner's global weighting."""
    learner = make(name, task)
    standard, _ = standardise_returns(memory.returns)
    times = []
    with threadpool_limits(learner.config.dual_threads, user_api="blas"):
        for _ in range(repeats):
            t = time.perf_counter()
            learner.weighting.select(memory.contexts, standard)
            times.append(time.perf_counter() - t)
    return float(np.median(times))


def floor(name: str, n: int, dim: int, diagnostics: dict[str, float], flops: float,
          exps: float, inputs: int = 4) -> tuple[float, str]:
    """Seconds of the FLOP and exp counts of one tell + ask (docs/algorithms.md#sec-8.1) at the
    measured rates, and the counts as text; ``inputs`` is the local regression's width (1 + d_c,
    1 + 2 d_c with ``local_features`` = "squares", 1 + 2 d_c + d_c (d_c - 1) / 2 with
    "quadratic"), the local dual's is 1 + d_c = 4."""
    k, packed, width = 4, dim * (dim + 1) // 2, dim + 1
    fit = 2 * Q * n * (inputs * inputs + inputs * width + width * (width + 1) // 2
                       + packed)  # steps 3-5
    fit += Q * (2 * dim**3 + 50 * 2 * dim)  # step 6: whitening, eigvalsh, bisection (~)
    locality = Q * n  # one exp per (query, sample)
    if name == "memory":
        evals = 1.0 + 1.5 * diagnostics.get("dual_iters_mean", 5.0)  # Armijo ~1.5 per step
        count_exp = locality + evals * Q * n
        count_flop = fit + evals * 2 * Q * n * (k + k + k * (k + 1) // 2)
    elif name == "hybrid":
        count_exp, count_flop = 2 * locality, fit
    elif name == "creps":
        count_exp, count_flop = 10 * n, 2 * n * 10 * 10 * 10 + 2 * Q * dim * dim
    elif diagnostics.get("gp_inducing_points", 0.0) > 0:  # eager, sparse GP: greedy rows and
        m = diagnostics["gp_inducing_points"]  # A (n m^2 each), two m x m solves per prediction
        predicted = Q + EAGER_REFERENCE
        count_exp = n * m + predicted * m
        count_flop = 2 * n * m * m + 2 * n * m * dim + 2 * predicted * m * m
    else:  # eager, exact GP: Cholesky and solve, prediction with bounded variance
        count_exp = n * n + Q * n
        count_flop = n**3 / 3 + 2 * n * n * (dim + 1) + 2 * Q * n * 300
    return count_flop / flops + count_exp / exps, f"{count_flop:.2g} FLOP + {count_exp:.2g} exp"


def truncation_table(task, memory: Samples, truncations=(5.0, 10.0, 20.0, 30.0),
                     neighbours=(500, 1000), repeats: int = 7) -> list[str]:
    """Kept fraction and dropped relative mass of q and of the memory learner's weights p when
    entries below max - T (log domain, per query) are dropped; the samples per query that carry
    all but 1e-3 / 1e-6 of the mass; and one local-dual evaluation (at the solution) in a gathered
    (Q, K) layout against the dense one, for K = the widest row kept at T and for fixed k."""
    learner = npss.make_learner("memory", task)
    arrays = prepare_memory(memory, task.context_low, task.context_high)
    queries = box_normalise(task.sample_contexts(Q, np.random.default_rng(2)), task.context_low,
                            task.context_high)
    locality = adaptive_locality(queries, arrays.contexts,
                                 learner.config, learner.config.min_ess_q_per_dim * task.param_dim)
    dual = local_weights(arrays, locality, learner.config, learner.epsilon)
    lines = []
    for name, weights in (("q", locality.q), ("p", dual.weights)):
        logs = np.log(np.maximum(weights, 1e-320))
        for t in truncations:
            keep = logs >= logs.max(axis=1, keepdims=True) - t
            dropped = (weights * ~keep).sum(axis=1) / (weights * keep).sum(axis=1)
            lines.append(f"  {name} T = {t:4.0f} nats: kept {keep.mean():6.1%} (max row "
                         f"{keep.mean(axis=1).max():6.1%}), dropped mass <= {dropped.max():.1e}, "
                         f"speed-up bound {1 / keep.mean():4.2f}x")
        mass = np.cumsum(-np.sort(-weights, axis=1), axis=1)
        for tol in (1e-3, 1e-6):
            needed = (mass < 1.0 - tol).sum(axis=1) + 1
            lines.append(f"  {name}: all but {tol:.0e} of the mass in {np.median(needed):5.0f} "
                         f"samples per query (median; max {needed.max()}) of {mass.shape[1]}")
    kernel = closed_form_locality(locality, arrays.centre)
    problem = _problem(arrays.returns, arrays.features, locality.log_q, kernel)
    phi_hat = locality.q @ problem.z[:, 1:]
    x = np.concatenate([dual.eta[:, None], dual.nu], axis=1)
    with blas_threads(learner.config.dual_threads):
        dense, _ = timed(lambda: _evaluate(x, None, problem, phi_hat, dual.epsilon), repeats)
        widths = [(f"T = {t:2.0f} (widest row)", int((locality.log_q >= locality.log_q.max(
            axis=1, keepdims=True) - t).sum(axis=1).max())) for t in truncations[:2]]
        widths += [(f"k = {k} neighbours", k) for k in neighbours]
        lines.append(f"  one local-dual evaluation, dense (Q, n) = ({Q}, {len(memory)}), log q in "
                     f"closed form: {dense * 1e3:.1f} ms")
        ordered = -np.sort(-locality.q, axis=1)
        for label, width in widths:
            seconds = gathered_evaluation(locality.log_q, problem, x, width, repeats)
            dropped = 1.0 - ordered[:, :width].sum(axis=1)
            lines.append(f"  gathered (Q, K) layout, {label}, K = {width}: {seconds * 1e3:.1f} ms,"
                         f" dense-vs-sparse speed-up {dense / seconds:4.2f}x; dropped q mass "
                         f"median {np.median(dropped):.1e}, max {dropped.max():.1e}")
    return lines


def gathered_evaluation(log_q, problem, x, width: int, repeats: int) -> float:
    """Median seconds of the dense evaluation's work (the exponent GEMM, max, exp, row sums and
    the moments of [z, z z^T]) in a gathered layout: every query's ``width`` largest locality
    entries, their log q (Q, K) and the per-sample rows z (Q, K, k) and moment columns (Q, K, 14)
    gathered once (untimed), the products batched with np.matmul."""
    index = np.argpartition(-log_q, width - 1, axis=1)[:, :width]
    gathered_log_q = np.take_along_axis(log_q, index, axis=1)
    z, z_moments = problem.z[index], problem.z_moments[index]
    direction = np.concatenate([np.ones((x.shape[0], 1)), -x[:, 1:]], axis=1) / x[:, :1]

    def run() -> None:
        ell = np.matmul(z, direction[:, :, None])[..., 0]
        ell += gathered_log_q
        ell -= ell.max(axis=1, keepdims=True)
        np.maximum(ell, EXP_FLOOR, out=ell)
        np.exp(ell, out=ell)
        flush_tiny(ell)
        total = ell.sum(axis=1)
        np.matmul(ell[:, None, :], z_moments)[:, 0, :] / total[:, None]

    return timed(run, repeats)[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="n = 3000 only, fewer repeats")
    parser.add_argument("--memory-iterations", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--learners", default=",".join(LEARNER_NAMES),
                        help="comma-separated benchmark names (default: all)")
    parser.add_argument("--scaling-only", action="store_true",
                        help="only part 4 (tell + ask as n grows)")
    parser.add_argument("--csv", metavar="PATH",
                        help="also write the per-learner table (part 1) to this CSV file")
    args = parser.parse_args()
    repeats = 3 if args.quick else args.repeats
    names = tuple(name for name in args.learners.split(",") if name)
    unknown = set(names) - set(LEARNER_NAMES)
    if unknown:
        parser.error(f"unknown learners {sorted(unknown)}; choose from {LEARNER_NAMES}")
    task = npss.make_task("hole")
    if args.scaling_only:
        scaling(task, names, repeats)
        return
    flops, exps = rates()
    print(f"machine: {flops / 1e9:.1f} GFLOP/s (1-thread GEMM), {exps / 1e9:.2f} Gexp/s")
    memory = hole_memory(3000, args.memory_iterations)
    print(f"hole memory: n = {len(memory)} after {args.memory_iterations} memory-learner "
          f"iterations; Q = {Q}, D = {task.param_dim}, d_c = {memory.contexts.shape[1]}")
    print(f"{'learner':11s} {'tell':>7s} {'ask':>7s} {'select':>7s} {'sel/it':>7s} "
          f"{'iter':>7s} {'floor':>7s} {'x floor':>7s}  counts")
    cold = time_learner("memory", task, memory, repeats, dual_seed_stride=0) \
        if "memory" in names else None
    rows = []
    for name in names:
        config = make(name, task).config
        result = time_learner(name, task, memory, repeats)
        selection = per_iteration = 0.0
        if name == "hybrid" or name.startswith("eager"):
            selection = time_selection(name, task, memory, max(1, repeats // 2))
            per_iteration = selection / max(config.cv_every, 1)
        total = result["total"] + per_iteration
        inputs = 1 + regression_features(np.zeros((1, memory.contexts.shape[1])),
                                         getattr(config, "local_features", "linear")).shape[1]
        seconds, counts = floor(name, len(memory), task.param_dim, result, flops, exps, inputs)
        rows.append({"learner": name, "n": len(memory), "queries": Q, "tell_s": result["tell"],
                     "ask_s": result["ask"], "selection_s": selection,
                     "selection_per_iteration_s": per_iteration, "iteration_s": total,
                     "floor_s": seconds, "x_floor": total / seconds, "counts": counts,
                     "gflops": flops / 1e9, "gexps": exps / 1e9})
        print(f"{name:11s} {result['tell']:7.3f} {result['ask']:7.3f} {selection:7.3f} "
              f"{per_iteration:7.3f} {total:7.3f} {seconds:7.3f} {total / seconds:7.1f}  {counts}"
              + (f"  (selection {per_iteration / total:.0%} of the iteration)"
                 if selection else ""))
        if name == "memory":
            print(f"{'  cold':11s} {cold['tell']:7.3f} {cold['ask']:7.3f} {'':7s} {'':7s} "
                  f"{cold['total']:7.3f}  duals without warm starts (dual_seed_stride=0): "
                  f"{cold['dual_iters_mean']:.1f} Newton iterations instead of "
                  f"{result['dual_iters_mean']:.1f}; warm-start speed-up "
                  f"{cold['total'] / result['total']:.2f}x")
        if name in ("memory", "hybrid"):
            threaded = time_learner(name, task, memory, repeats, query_threads=THREADS)
            print(f"{'  threads':11s} {threaded['tell']:7.3f} {threaded['ask']:7.3f} {'':7s} "
                  f"{'':7s} {threaded['total']:7.3f}  query_threads={THREADS} (the same "
                  f"numbers): speed-up {result['total'] / threaded['total']:.2f}x")
    if args.csv:
        pd.DataFrame(rows).to_csv(args.csv, index=False, float_format="%.6g")
        print(f"wrote {args.csv}")
    print("truncated locality (the dense layout is kept; what a truncated one would gain):")
    for line in truncation_table(task, memory):
        print(line)
    if args.quick:
        return
    scaling(task, names, repeats)


def scaling(task, names: tuple[str, ...], repeats: int) -> None:
    """Part 4: median tell + ask at each n of N_SCALING and the fitted exponent of t ~ n^a."""
    print(f"scaling: tell + ask, Q = {Q}, initial hole memories")
    memories = {}
    for name in names:
        sizes, times = [], []
        for n in N_SCALING:
            if getattr(make(name, task).config, "gp_method", "") == "exact" and n > 3000:
                print(f"  {name:11s} n = {n:6d}: skipped (exact GP: an n x n kernel, "
                      f"{8 * n * n / 1e9:.1f} GB, and an O(n^3) Cholesky)")
                continue
            if n not in memories:
                memories[n] = hole_memory(n, 0)
            result = time_learner(name, task, memories[n], max(2, repeats // 2))
            sizes.append(n)
            times.append(result["total"])
            extra = (f" (tell {result['tell']:.3f} s, ask {result['ask']:.3f} s, "
                     f"m = {result['gp_inducing_points']:.0f})"
                     if result.get("gp_inducing_points") else "")
            print(f"  {name:11s} n = {n:6d}: {result['total']:.3f} s{extra}", flush=True)
        if len(sizes) > 1:
            slope = np.polyfit(np.log(sizes), np.log(times), 1)[0]
            print(f"  {name:11s} fitted exponent t ~ n^{slope:.2f}")


if __name__ == "__main__":
    main()
