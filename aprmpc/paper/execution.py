"""How the reproduction's runs are executed: each distinct run once, in a process pool.

``run_all`` is the reproduction's execution engine, moved here unchanged from
``scripts/reproduce_paper.py``: the runs sorted by their expected cost, ``jobs`` spawned
worker processes (or this process when ``jobs == 1``), a progress line per finished run.
It is the one place to change to run them elsewhere (e.g. a cluster).
"""

from __future__ import annotations

from . import experiments as paper

LABELS = paper.CONTROLLER_LABELS

__all__ = ["run_all"]


def _cost(spec: paper.RunSpec) -> float:
    mpc = 2.5 if spec.controller in ("aprmpc", "mpc") else 1.0
    dist = 1.5 if spec.scenario[0] != "nominal" else 1.0
    return spec.duration * mpc * dist


def _progress(i: int, n: int, spec: paper.RunSpec, res: dict, uses: list[str]) -> None:
    m = res["metrics"]
    where = ", ".join(uses)
    lam = f" λ={spec.lam:g}" if spec.lam is not None else ""
    scen = spec.scenario[0] + "".join(f" {k}={v:g}" for k, v in spec.scenario[1])
    status = "" if res["status"] == "complete" else f"  [{res['status']}]"
    print(f"[{i:>3}/{n}] {where}: {LABELS[spec.controller]}{lam} · {scen} · "
          f"{spec.duration:g} s → RMSE {m['rmse']:.2e} (tail {m['rmse_tail']:.2e}), "
          f"IAFV {m['iafv']:.2e} N·m  ({res['wall_s']:.1f} s){status}", flush=True)


def run_all(specs: dict[str, list[paper.RunSpec]], jobs: int) -> dict[str, dict]:
    """Run every distinct spec once; returns results by key (progress printed)."""
    unique: dict[str, paper.RunSpec] = {}
    uses: dict[str, list[str]] = {}
    for exp, lst in specs.items():
        for s in lst:
            unique.setdefault(s.key, s)
            if s.keep and not unique[s.key].keep:  # the figure run needs the series
                unique[s.key] = s
            uses.setdefault(s.key, [])
            if exp not in uses[s.key]:
                uses[s.key].append(exp)
    todo = sorted(unique.values(), key=_cost, reverse=True)
    n = len(todo)
    out: dict[str, dict] = {}
    if jobs <= 1:
        for i, s in enumerate(todo, 1):
            out[s.key] = paper.simulate(s)
            _progress(i, n, s, out[s.key], uses[s.key])
        return out
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        futs = {pool.submit(paper.simulate, s): s for s in todo}
        for i, fut in enumerate(as_completed(futs), 1):
            s = futs[fut]
            out[s.key] = fut.result()
            _progress(i, n, s, out[s.key], uses[s.key])
    return out
