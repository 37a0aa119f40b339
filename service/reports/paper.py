"""The seed paper's experiment end to end: Table 2 via-points, Table 1 limits, NSGA-II and the
weighted-sum method, the paper's own A/B/C timings re-evaluated, a report, plots and a PlanResult."""
from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from scancell.cell.config import CELL_DIR, read_yaml
from scancell.cell.motion import spline
from scancell.cell.motion.trajectory import Trajectory
from scancell.cell.motion.verify import verify
from scancell.schemas.results import PlanResult
from scancell.service.planning import decision
from scancell.service.planning.energy import energy_model
from scancell.service.planning.optimize import OptimizerSettings, nsga2, weighted
from scancell.service.planning.plan import candidates_from
from scancell.service.planning.timing import TimingProblem
from scancell.service.reports import tables

if TYPE_CHECKING:
    from scancell.cell.model import CellModel


REFERENCE = CELL_DIR / "reference" / "paper.yaml"


def reference() -> dict:
    return read_yaml(REFERENCE)


def problem(cell: CellModel, energy: str = "rigid", ref: dict | None = None) -> TimingProblem:
    ref = ref or reference()
    Q = np.array(ref["via_points_rad"], dtype=float)
    n = len(Q) - 1
    lo, hi = ref["bounds_s"]
    model = energy_model(energy, cell.robot)
    return TimingProblem(Q, cell.limits_paper, np.full(n, float(lo)), np.full(n, float(hi)), cell.rnea, model,
                         name="paper-table2")


def _hypervolume(F: np.ndarray, ideal: np.ndarray, nadir: np.ndarray) -> float:
    from pymoo.indicators.hv import HV

    if len(F) == 0:
        return 0.0
    N = (F - ideal) / np.where(nadir - ideal > 0, nadir - ideal, 1.0)
    return float(HV(ref_point=np.full(F.shape[1], 1.1))(N))


def paper_settings(ref: dict | None = None, population: int | None = None, generations: int | None = None,
                   seed: int = 1) -> OptimizerSettings:
    """The paper's NSGA-II and GWO settings (``cell/reference/paper.yaml``), population and
    generations optionally changed."""
    ref = ref or reference()
    n = ref["nsga2"]
    return OptimizerSettings(population=n["population"] if population is None else population,
                             generations=n["generations"] if generations is None else generations, seed=seed,
                             crossover=n["crossover"], mutation=n["mutation"], gwo_agents=ref["gwo"]["agents"],
                             gwo_iterations=ref["gwo"]["iterations"])


def _plot_all(out_dir: Path, F, marks: dict, others: dict, title: str, profiles: list) -> list[str]:
    """The figures (in a worker process: matplotlib's import and drawing off the result's path)."""
    from scancell.service.reports import plots

    for path, traj, limits, caption, knots in profiles:
        plots.joint_profiles(path, traj, limits, caption, knots)
    plots.pareto(out_dir / "pareto.png", F, marks, others, title)
    return [p.name for p, *_ in profiles]


def run(cell: CellModel, out_dir: Path, settings: OptimizerSettings | None = None, energy: str = "rigid",
        progress: Callable[[str], None] = lambda s: None, free_knots: int | None = None,
        weighted_solvers: tuple[str, ...] = ("gwo",)) -> dict:
    """Run the experiment and write pareto.json, report.md, pareto.png and joint plots into out_dir.
    ``free_knots`` K (0: the reference's): also the fastest trajectory with K free knots per
    segment (:mod:`scancell.service.planning.knots`), verified at 1 ms and certified collision-free.
    ``weighted_solvers``: the weighted-sum method by the paper's GWO, and by pymoo's DE with "de".
    The figures are drawn by a worker process while the candidates are verified."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    # started now, so its imports overlap the optimisation (spawn: no state of this process is shared)
    drawer = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
    drawer.submit(int)
    ref = reference()
    settings = settings or paper_settings(ref)
    prob = problem(cell, energy, ref)
    timings = {}
    names = cell.joint_names

    def report_gen(stage, gen, total, best):
        if best is not None:
            progress(f"  NSGA-II generation {gen:4d}/{total}: fastest {best[0]:.2f} s, "
                     f"smoothest {best[1]:.2f} deg/s³, least energy {best[2]:.1f} J")

    progress(f"NSGA-II: population {settings.population}, {settings.generations} generations, seed {settings.seed}")
    t0 = time.perf_counter()
    res = nsga2(prob, settings, report_gen)
    timings.update({f"optimise_{k}": v for k, v in res.timings_ms.items()})
    X, F = res.X, res.F
    progress(f"front: {len(X)} candidates, {res.n_evaluations} evaluations, "
             f"{(time.perf_counter() - t0):.2f} s")

    # the paper's own duration vectors in our model (dense evaluation)
    t1 = time.perf_counter()
    paper_eval = {}
    for name, p in ref["points"].items():
        h = np.array(p["durations_s"], dtype=float)
        ev = prob.evaluate(h[None], 64)
        rep = verify(Trajectory.through(prob.via_points, h), prob.limits, cell)
        kind, joint, ratio = ev.binding(0, names)
        paper_eval[name] = {"durations_s": h.tolist(), "time_s": float(ev.F[0, 0]), "jerk_deg_s3": float(ev.F[0, 1]),
                            "energy_j": float(ev.F[0, 2]), "feasible": bool(rep.ok), "verifier": rep.summary(),
                            "binding": {"kind": kind, "joint": joint, "ratio_to_limit": ratio},
                            "reported": {k: p[k] for k in ("time_s", "jerk_deg_s3", "energy_j")}}
    timings["paper_points_ms"] = (time.perf_counter() - t1) * 1e3

    # the figures of the front and the chosen candidates, drawn while the rest is computed
    chosen = {"min_time": decision.select(F, "min_time"), "knee": decision.select(F, "knee"),
              "min_jerk": decision.select(F, "min_jerk"), "min_energy": decision.select(F, "min_energy")}
    marks = {"min time": chosen["min_time"], "knee": chosen["knee"], "min jerk": chosen["min_jerk"]}
    others = {f"paper {k}": [v["time_s"], v["jerk_deg_s3"], v["energy_j"]] for k, v in paper_eval.items()}
    profiles = [(out_dir / f"joints_{name}.png", Trajectory.through(prob.via_points, X[chosen[name]]), prob.limits,
                 f"{name}: T = {F[chosen[name], 0]:.2f} s, jerk {F[chosen[name], 1]:.2f} deg/s³, "
                 f"energy {F[chosen[name], 2]:.1f} J", np.concatenate([[0], np.cumsum(X[chosen[name]])]))
                for name in ("min_time", "knee", "min_jerk")]
    drawing = drawer.submit(_plot_all, out_dir, F, marks, others,
                            f"NSGA-II front, Table 2 via-points, Table 1 limits ({prob.energy.name} energy)", profiles)

    # weighted-sum method: the paper's GWO settings (and pymoo's DE on request)
    t2 = time.perf_counter()
    weighted_rows = []
    for row in ref["table3"]:
        entry = {"weights": row["weights"], "paper_fitness": row["fitness"],
                 "paper_durations_printed": row["durations_s_printed"]}
        for solver in weighted_solvers:
            x, ev, n_eval = weighted(prob, settings, row["weights"], solver, res.fastest)
            entry[solver] = {"durations_s": x.tolist(), "time_s": float(ev.F[0, 0]), "jerk_deg_s3": float(ev.F[0, 1]),
                             "energy_j": float(ev.F[0, 2]), "feasible": bool(ev.feasible[0]), "evaluations": n_eval}
        weighted_rows.append(entry)
        progress(f"weighted {row['weights']}: " + ", ".join(f"{s.upper()} {entry[s]['time_s']:.2f} s"
                                                           for s in weighted_solvers))
    timings["weighted_ms"] = (time.perf_counter() - t2) * 1e3

    # decision making and independent verification of every candidate
    t3 = time.perf_counter()
    reports = [verify(Trajectory.through(prob.via_points, x), prob.limits, cell) for x in X]
    n_ok = sum(r.ok for r in reports)
    progress(f"verifier: {n_ok}/{len(X)} candidates hold every limit at 1 ms")
    ws = cell.workspace()
    clear = []
    for x in X:
        tr = Trajectory.through(prob.via_points, x)
        clear.append(min(ws.collision.min_distance(q) for q in tr.evaluate(tr.times(0.1))))
    collision_reports = {}
    for name in ("min_time", "knee", "min_jerk"):
        rep = verify(Trajectory.through(prob.via_points, X[chosen[name]]), prob.limits, cell, certify_collision=True)
        collision_reports[name] = rep.to_dict() | {"summary": rep.summary()}
    timings["verify_ms"] = (time.perf_counter() - t3) * 1e3

    knots = None if free_knots is None else _free_knots(cell, prob, res.fastest.durations_s, ref, free_knots,
                                                         out_dir, progress)
    if knots is not None:
        timings["free_knots_ms"] = knots["ms"]

    pw = decision.pseudo_weights(F)
    cands = candidates_from(X, res.evaluation, clear, pw)
    all_F = np.vstack([F] + [np.array([[v["time_s"], v["jerk_deg_s3"], v["energy_j"]]]) for v in paper_eval.values()])
    ideal, nadir = all_F.min(axis=0), all_F.max(axis=0)
    paper_feasible = np.array([[v["time_s"], v["jerk_deg_s3"], v["energy_j"]] for v in paper_eval.values() if v["feasible"]])
    hv = {"ours": _hypervolume(F, ideal, nadir),
          "paper_points_reevaluated_feasible": _hypervolume(paper_feasible.reshape(-1, 3), ideal, nadir),
          "normalisation": {"ideal": ideal.tolist(), "nadir": nadir.tolist(), "reference_point": 1.1}}
    for v in paper_eval.values():
        p = np.array([v["time_s"], v["jerk_deg_s3"], v["energy_j"]])
        dom = np.all(p >= F, axis=1) & np.any(p > F, axis=1)
        v["dominated_by"] = int(dom.sum())
    result = PlanResult(
        task_id="paper-table2", candidates=cands, recommended=chosen["knee"], via_points=prob.via_points,
        timings_ms=timings, algorithm="nsga2", energy_model=prob.energy.name, limits=prob.limits,
        bounds_s=[prob.lower_s.tolist(), prob.upper_s.tolist()],
        settings={"population": settings.population, "generations": settings.generations,
                  "seed": settings.seed, "crossover": settings.crossover, "mutation": settings.mutation},
        clearance_period_s=0.1, policies=chosen, hypervolume=hv,
        time_optimal_s=float(res.fastest.durations_s.sum()))
    (out_dir / "pareto.json").write_text(json.dumps(result.to_dict(), indent=1, allow_nan=False))

    t4 = time.perf_counter()
    figures = dict(zip(("min_time", "knee", "min_jerk"), drawing.result()))
    drawer.shutdown()
    timings["figures_wait_ms"] = (time.perf_counter() - t4) * 1e3
    summary = {"front_size": len(X), "time_optimal_s": float(res.fastest.durations_s.sum()),
               "fastest_on_front_s": float(F[:, 0].min()), "nsga2_ms": res.timings_ms.get("nsga2"),
               "anchors_ms": res.timings_ms.get("anchors"), "verified": f"{n_ok}/{len(X)}", "hypervolume": hv,
               "paper_points": paper_eval, "weighted": weighted_rows, "policies": chosen,
               "collision": collision_reports, "figures": figures, "scanner_kg": cell.config.scanner.mass_kg,
               "free_knots": knots}
    (out_dir / "report.md").write_text(_report(summary, result, ref, prob, settings))
    progress(f"wrote {out_dir / 'pareto.json'}, {out_dir / 'report.md'}, {out_dir / 'pareto.png'}, "
             + ", ".join(str(out_dir / f) for f in figures.values()))
    return summary


def _free_knots(cell: CellModel, prob: TimingProblem, anchor_h: np.ndarray, ref: dict, per_segment: int, out_dir: Path,
                progress: Callable[[str], None]) -> dict:
    """The fastest trajectory with free knots, verified (limits at 1 ms, clearance for all t), its
    joint profiles plotted; what the report and the CLI say of it."""
    from scancell.service.planning.knots import KnotSettings, refine

    fk = ref["free_knots"]
    k = per_segment or int(fk["per_segment"])
    progress(f"free knots: {k} per segment, SLSQP from the {anchor_h.sum():.3f} s anchor")
    given = {key: fk[key] for key in ("binding", "max_iterations", "rounds") if key in fk}
    r = refine(prob, anchor_h, KnotSettings(per_segment=k, **given))
    traj = Trajectory.through(r.via_points, r.durations_s)
    rep = verify(traj, prob.limits, cell, certify_collision=True)
    reference_s = float(ref["free_knots"]["collocation_reference_s"])
    from scancell.service.reports import plots

    plots.joint_profiles(out_dir / "joints_free_knots.png", traj, prob.limits,
                         f"{r.free_knots} free knots: T = {r.time_s:.3f} s", spline.knots_from_durations(r.durations_s))
    (out_dir / "free_knots.json").write_text(json.dumps(
        {"status": r.status.value, "per_segment": k, "via_points_rad": r.via_points.tolist(),
         "durations_s": r.durations_s.tolist(), "given": r.given.tolist(), "time_s": r.time_s,
         "verification": rep.to_dict()}, indent=1))
    progress(f"free knots: {r.time_s:.3f} s ({r.status.value}, {r.free_knots} knots, {r.iterations} SLSQP "
             f"iterations), {r.time_s / reference_s:.3f}x the {reference_s:g} s collocation reference; verifier: "
             f"{rep.summary()}")
    return {"status": r.status.value, "per_segment": k, "knots": r.free_knots, "time_s": r.time_s,
            "anchor_s": r.anchor_s, "ratio_to_anchor": r.time_s / r.anchor_s, "reference_s": reference_s,
            "ratio_to_reference": r.time_s / reference_s, "iterations": r.iterations, "verified": rep.ok,
            "verifier": rep.summary(), "min_clearance_m": rep.min_clearance_m, "ms": r.timings_ms["knots"],
            "figure": "joints_free_knots.png"}


def _f(x, nd=2):
    return "—" if x is None else f"{x:.{nd}f}"


def _report(s: dict, result: PlanResult, ref: dict, prob: TimingProblem, settings: OptimizerSettings) -> str:
    c = {k: result.candidates[i] for k, i in s["policies"].items()}
    L = []
    L.append("# Reproduction of the seed paper's experiment\n")
    L.append("Via-points: Table 2 (13 nodes). Limits: Table 1 (velocity 100 deg/s, acceleration 800 deg/s², "
             "jerk 60 deg/s³ on every joint; ranges ±180/±135 deg), torque: the vendor effort limits. "
             f"Durations in [{prob.lower_s[0]:g}, {prob.upper_s[0]:g}] s per segment. NSGA-II (pymoo): population "
             f"{settings.population}, {settings.generations} generations, SBX crossover {settings.crossover}, "
             f"polynomial mutation {settings.mutation} per variable, seed {settings.seed}. Energy model: "
             f"`{prob.energy.name}` (eq. 13 on Pinocchio inverse dynamics of our EC66 model with a "
             f"{s['scanner_kg']:g} kg scanner).\n")
    L.append("## Summary\n")
    L.append("| figure | value |\n|---|---:|")
    L.append(f"| NSGA-II run (50 x 200, 3 objectives, constraints) | {_f(s['nsga2_ms'] / 1e3, 3)} s |")
    L.append(f"| time-optimal anchor (SLSQP) | {_f(s['anchors_ms'] / 1e3, 3)} s |")
    L.append(f"| front size | {s['front_size']} |")
    L.append(f"| time-optimal timing under Table 1 limits | {_f(s['time_optimal_s'])} s |")
    L.append(f"| fastest on the front | {_f(s['fastest_on_front_s'])} s |")
    fk = s.get("free_knots")
    if fk:
        L.append(f"| fastest with {fk['per_segment']} free knots per segment ({fk['knots']} knots, "
                 f"{'verified' if fk['verified'] else 'NOT verified'}) | {_f(fk['time_s'], 3)} s "
                 f"({_f(fk['ratio_to_anchor'], 3)}x the anchor, {_f(fk['ratio_to_reference'], 3)}x the "
                 f"{fk['reference_s']:g} s collocation reference) |")
    L.append(f"| candidates passing the independent verifier (1 ms) | {s['verified']} |")
    hv = s["hypervolume"]
    L.append(f"| hypervolume of our front (normalised, ref 1.1) | {hv['ours']:.4f} |")
    L.append(f"| hypervolume of the paper's feasible A/B/C, same normalisation | "
             f"{hv['paper_points_reevaluated_feasible']:.4f} |\n")
    L.append("How much each objective varies across the front:\n")
    L += [*tables.front_spread(result.candidates), ""]

    L.append("## Table 5 (Fig. 6(b)) side by side\n")
    L.append("Paper: the values it reports. Re-evaluated: the paper's own duration vectors (Fig. 6(b) text) "
             "through our spline and model; *feasible* means they pass our verifier under Table 1 limits. "
             "Ours: the front's min-time, knee and min-jerk candidates.\n")
    L.append("| point | paper T [s] | paper jerk [deg/s³] | paper energy [J] | re-eval. T | re-eval. jerk | "
             "re-eval. energy | feasible | binding limit (ratio) | our front points dominating it |")
    L.append("|---|---:|---:|---:|---:|---:|---:|:-:|---|---:|")
    for name, v in s["paper_points"].items():
        t5 = ref["table5"][name]
        b = v["binding"]
        L.append(f"| {name} | {t5['time_s']} | {t5['jerk_deg_s3']} | {t5['energy_j']} | {_f(v['time_s'])} | "
                 f"{_f(v['jerk_deg_s3'])} | {_f(v['energy_j'], 1)} | {'yes' if v['feasible'] else 'no'} | "
                 f"{b['kind']} {b['joint']} ({b['ratio_to_limit']:.2f}) | {v['dominated_by']} |")
    L.append("")
    L.append("| ours | T [s] | jerk [deg/s³] | energy [J] | peak velocity [deg/s] | peak acceleration [deg/s²] | "
             "peak jerk [deg/s³] | min clearance [m] |")
    L.append("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name in ("min_time", "knee", "min_jerk", "min_energy"):
        k = c[name]
        L.append(f"| {name} | {_f(k.time_s)} | {_f(k.jerk_deg_s3)} | {_f(k.energy_j, 1)} | "
                 f"{_f(np.degrees(k.peaks['velocity_rad_s']).max(), 1)} | "
                 f"{_f(np.degrees(k.peaks['acceleration_rad_s2']).max(), 1)} | "
                 f"{_f(np.degrees(k.peaks['jerk_rad_s3']).max(), 1)} | {_f(k.min_clearance_m, 3)} |")
    L.append("")
    L.append("Reported by the paper for Fig. 6(a) (Table 4): " + ", ".join(
        f"{k}: T {v['time_s']} s, energy {v['energy_j']} J, jerk {v['jerk_deg_s3']} deg/s³" for k, v in ref["table4"].items())
        + ".\n")
    L.append("The paper's point A is faster than its own jerk limit allows in our model; its energies are an "
             "order of magnitude above ours: with our CAD inertias (10 kg moving) and these slow motions the "
             "energy of eq. 13 is dominated by gravity work along the (fixed) path, which barely depends on "
             "timing. The `motor` energy model (copper and friction losses, `--energy motor`) makes slower "
             "trajectories cost more, the trade-off a real drive shows.\n")
    L.append("## Table 3: weighted-sum method\n")
    L.append("Objectives normalised to [0, 1] between the time-optimal and the slowest (upper-bound) timing. "
             f"GWO: the paper's settings ({settings.gwo_agents} agents, {settings.gwo_iterations} iterations). "
             + (f"DE (`scancell paper --with-de`): pymoo's DE/rand/1/bin, population {settings.de_population}, "
                f"{settings.de_generations} generations, with pymoo's constraint handling." if "de" in
                (s["weighted"][0] if s["weighted"] else {}) else "") + "\n")
    solvers = [k for k in ("gwo", "de") if s["weighted"] and k in s["weighted"][0]]
    L.append("| weights | paper fitness | paper durations | " + " | ".join(f"{k.upper()} T / jerk / energy | "
                                                                        f"{k.upper()} feasible" for k in solvers) + " |")
    L.append("|---|---:|---|" + "---|:-:|" * len(solvers))
    for row in s["weighted"]:
        L.append(f"| {row['weights']} | {row['paper_fitness']} | {row['paper_durations_printed']} | " + " | ".join(
            f"{_f(g['time_s'])} / {_f(g['jerk_deg_s3'])} / {_f(g['energy_j'], 1)} | {'yes' if g['feasible'] else 'no'}"
            for g in (row[k] for k in solvers)) + " |")
    L.append("\nThe paper's fitness values are not comparable (its normalisation is not stated).\n")
    L.append("## Verification\n")
    L.append("Every candidate was re-checked by `cell/motion/verify.py` (scipy B-spline, `pinocchio.rnea`) at 1 ms "
             f"against Table 1 and the torque limits: {s['verified']} pass. The chosen candidates' clearance in the "
             "default cell, certified for all t (conservative advancement between samples on the smaller of the "
             "python-fcl and the coal distance of each pair; the minimum is the certified lower bound):\n")
    for name, rep in s["collision"].items():
        L.append(f"- {name}: {rep['summary']}; minimum clearance {rep['min_clearance_m']:.3f} m")
    L.append("\n## Files\n")
    L.append("- `pareto.json`: the PlanResult (candidates with durations, objectives, per-joint peaks, clearance)")
    L.append("- `pareto.png`: the front (three projections and 3-D), with the paper's A/B/C re-evaluated")
    for name, f in s["figures"].items():
        L.append(f"- `{f}`: joint position, velocity, acceleration and jerk of the {name} candidate (Figs. 8-10)")
    return "\n".join(L) + "\n"
