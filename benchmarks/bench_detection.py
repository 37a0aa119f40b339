"""Defect detection on seeded as-built parts: the whole chain as the cell runs it.

Per part the nominal task is planned once; then each seeded as-built part (dents and bumps of known
depth and diameter placed where the plan covers the region, a placement error of up to 3 mm and 1
degree) is scanned by the simulated scanner along the planned trajectory (open3d ray casting, the
scanner's range noise), and the cloud is inspected against the nominal (registration, signed
deviation, DBSCAN defects). A true defect is *found* when a reported defect of its kind lies within
max(5 mm, its radius) of its centre (5 mm: the placement error a weakly held registration may leave
in place, which the inspection reports as a finding; the localisation error is tabled); a reported
defect matching none is a *false alarm*. Each part type also gets defect-free parts.

The tables: detection rate by depth and diameter, the depth error of the defects found (peak
deviation against the true depth), their size error (the reported extent against the width of the
cosine profile beyond the tolerance), false alarms, and per diameter the smallest depth found on
at least 95 % of the trials at it and every greater depth (the empirical rate over n trials: with
n < 20 a single miss decides it).

Holes: on the bolted housing (four holes through its flange) one hole per part is moved by 0.25-2
mm or left undrilled; each hole's reported status is tabled against the truth, with the error of
its measured centre.

Run: ``.venv/bin/python benchmarks/bench_detection.py [--parts door housing sloped_plate ...]
[--seeds N] [--tolerance-mm 0.2] [--hole-parts 10]``.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scancell.cell import model as cell_model  # noqa: E402
from scancell.cell.geometry import coverage as cov  # noqa: E402
from scancell.cell.geometry import inspection as ins  # noqa: E402
from scancell.scanner_sim import as_built as ab  # noqa: E402
from scancell.scanner_sim.assembler import task_region  # noqa: E402
from scancell.scanner_sim.scanner import simulate_scan  # noqa: E402
from scancell.schemas.task import parse  # noqa: E402
from scancell.service.planning.plan import chosen_trajectory, plan, task_cell  # noqa: E402
from tests.parts import case_cells  # noqa: E402
from tests.service.planning.test_scan_quality import scan_task  # noqa: E402

DEPTHS_MM = (0.15, 0.25, 0.35, 0.5, 0.8)
DIAMETERS_MM = (5.0, 10.0, 15.0)
PER_PART = 3                     # defects per as-built part


def _task(name: str, cases: dict):
    if name in ("door", "housing"):
        doc = json.loads((ROOT / "examples" / f"scan_{'door_panel' if name == 'door' else 'housing'}.json").read_text())
        return cell_model.load(), doc
    cell, region, over = cases[name]
    return cell, scan_task(name, region, over)


def _eligible(region: cov.Region, covered: np.ndarray) -> np.ndarray:
    """Region samples a defect of 15 mm can be centred on: covered all round (within 12 mm)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(region.points)
    ok = covered.copy()
    for i in np.flatnonzero(ok):
        nb = tree.query_ball_point(region.points[i], 0.012)
        ok[i] = covered[nb].all() and (region.group[nb] == region.group[i]).all()
    return np.flatnonzero(ok)


def _defects(rng, cell, region, pick: np.ndarray, combos: list) -> list[ab.Defect]:
    X_PW = np.linalg.inv(cell.X_WP)
    out: list[ab.Defect] = []
    for _ in range(400):
        if len(out) == PER_PART or not combos:
            break
        i = int(rng.choice(pick))
        c_W = region.points[i]
        if any(np.linalg.norm(c_W - (cell.X_WP @ np.r_[d.center_P, 1.0])[:3]) < 0.05 for d in out):
            continue
        depth_mm, dia_mm = combos.pop()
        out.append(ab.Defect(str(rng.choice(["dent", "bump"])), (X_PW @ np.r_[c_W, 1.0])[:3], dia_mm * 1e-3,
                             depth_mm * 1e-3))
    return out


def _expected_extent(d: ab.Defect, tol: float) -> float:
    """The width of the cosine profile's part beyond the tolerance (0 when it never leaves it)."""
    if d.depth_m <= tol:
        return 0.0
    R = d.diameter_m / 2.0
    return 2.0 * R / np.pi * float(np.arccos(2.0 * tol / d.depth_m - 1.0))


def run_part(name: str, cell, doc: dict, seeds: int, tol: float, rng_seed: int, log) -> dict:
    doc = {**doc, "optimizer": {"population": 16, "generations": 8, "seed": 3}}
    task = parse(doc)
    tc = task_cell(task, cell)
    t0 = time.perf_counter()
    res = plan(doc, cell)
    traj, windows, _ = chosen_trajectory(res)
    region = task_region(tc, task.waypoints)
    nominal = simulate_scan(tc, traj, windows, np.random.default_rng(0))
    covered = cov.covered_by(region, nominal["points"], cov.COVERAGE_RADIUS_M)
    pick = _eligible(region, covered)
    log(f"[{name}] planned in {time.perf_counter() - t0:.1f} s; {len(pick)} of {region.n} samples can take a defect")
    rng = np.random.default_rng(rng_seed)
    grid = [(a, b) for a in DEPTHS_MM for b in DIAMETERS_MM]
    rows, alarms, clean_alarms, parts, clean = [], 0, 0, 0, 0
    spec = ins.InspectionSpec(tolerance_m=tol)
    for s in range(seeds + 1):
        combos = [] if s == 0 else [grid[k % len(grid)] for k in rng.permutation(len(grid))[:PER_PART]]
        defects = _defects(rng, tc, region, pick, combos) if combos else []
        built = ab.build(tc.workpiece, tuple(defects), ab.placement(rng))
        t = time.perf_counter()
        sim = simulate_scan(ab.as_built_cell(tc, built), traj, windows, rng)
        r = ins.inspect(tc, sim["points"], region, spec)
        matched: set[int] = set()
        for d in defects:
            c_W = (tc.X_WP @ np.r_[d.center_P, 1.0])[:3]
            found = [k for k, f in enumerate(r.defects) if f.kind == d.kind and k not in matched
                     and np.linalg.norm(f.center_W - c_W) < max(0.005, d.diameter_m / 2)]
            f = r.defects[found[0]] if found else None
            if found:
                matched.add(found[0])
            elif d.depth_m > tol:
                near = min(r.defects, key=lambda x: float(np.linalg.norm(x.center_W - c_W)), default=None)
                log(f"[{name}]   missed: {d.kind} {d.depth_m * 1e3:.2f} mm deep, Ø {d.diameter_m * 1e3:.0f} mm; nearest "
                    + ("none" if near is None else f"{near.kind} {abs(near.peak_deviation_m) * 1e3:.2f} mm at "
                       f"{np.linalg.norm(near.center_W - c_W) * 1e3:.1f} mm"))
            rows.append({"depth_mm": d.depth_m * 1e3, "diameter_mm": d.diameter_m * 1e3, "found": f is not None,
                         "depth_err_mm": (abs(f.peak_deviation_m) - d.depth_m) * 1e3 if f else None,
                         "size_err_mm": (float(np.max(f.extent_m[:2])) - _expected_extent(d, tol)) * 1e3 if f else None,
                         "loc_err_mm": float(np.linalg.norm(f.center_W - c_W)) * 1e3 if f else None,
                         "weakly_held": r.registration.held < spec.min_registration_held,
                         "registered": r.registration.ok})
        extra = len(r.defects) - len(matched)
        if s == 0:
            clean += 1
            clean_alarms += extra
        else:
            parts += 1
            alarms += extra
        log(f"[{name}] part {s}: {len(defects)} defects, {len(matched)} found, {extra} false alarms, verdict "
            f"{r.verdict}, rmse {r.registration.rmse_m * 1e6:.0f} µm, held {r.registration.held:.4f}, inspected {r.inspected:.1%} "
            f"({time.perf_counter() - t:.1f} s)")
    return {"rows": rows, "alarms": alarms, "parts": parts, "clean": clean, "clean_alarms": clean_alarms,
            "inspected": float(covered.mean())}


HOLE_SHIFTS_MM = (0.25, 0.5, 1.0, 2.0)   # one hole per part moved this far (or, every fifth part, missing)


def run_holes(cell, seeds: int, tol: float, log) -> list[dict]:
    """The bolted housing example (its flange's four holes inspected): per seeded part one hole moved
    by one of ``HOLE_SHIFTS_MM`` or left undrilled, and a placement error; each hole's status as
    reported against the truth, and the position error of every hole measured."""
    doc = json.loads((ROOT / "examples" / "scan_housing.json").read_text())
    doc = {**doc, "workpiece": {**doc["workpiece"], "source": "builtin:bolted_housing"},
           "optimizer": {"population": 16, "generations": 8, "seed": 3}}
    task = parse(doc)
    tc = task_cell(task, cell)
    traj, windows, _ = chosen_trajectory(plan(doc, cell))
    region = task_region(tc, task.waypoints)
    rng = np.random.default_rng(77)
    spec = ins.InspectionSpec(tolerance_m=tol)
    R = tc.X_WP[:3, :3]
    rows = []
    for s in range(seeds):
        hole = tc.workpiece.holes[s % len(tc.workpiece.holes)].name
        a = rng.uniform(0.0, 2 * np.pi)
        shift = HOLE_SHIFTS_MM[s % len(HOLE_SHIFTS_MM)] * 1e-3 * np.array([np.cos(a), np.sin(a), 0.0])
        change = ab.HoleChange(hole, "missing") if s % 5 == 4 else ab.HoleChange(hole, "shifted", shift)
        built = ab.build(tc.workpiece, (), ab.placement(rng), holes=(change,))
        r = ins.inspect(tc, simulate_scan(ab.as_built_cell(tc, built), traj, windows, rng)["points"], region, spec)
        for h in r.holes:
            moved = h.name == hole and change.kind == "shifted"
            true_W = h.center_W + (R @ shift if moved else 0.0)
            truth = "missing" if h.name == hole and change.kind == "missing" else \
                f"shifted {np.linalg.norm(shift) * 1e3:g} mm" if moved else "ok"
            rows.append({"truth": truth, "reported": h.status, "should_fail": truth == "missing" or
                         (moved and np.linalg.norm(shift) > spec.hole_position_tolerance_m),
                         "pos_err_mm": None if h.measured_center_W is None else
                         float(np.linalg.norm(h.measured_center_W - true_W)) * 1e3,
                         "dia_err_mm": None if h.measured_diameter_m is None else
                         (h.measured_diameter_m - h.diameter_m) * 1e3})
        log(f"[holes] part {s}: {hole} {change.kind}{'' if change.kind == 'missing' else f' {np.linalg.norm(shift) * 1e3:g} mm'}"
            f" -> {', '.join(f'{h.name} {h.status}' for h in r.holes)}; verdict {r.verdict}")
    return rows


def print_holes(rows: list[dict], tol_hole_mm: float) -> None:
    print(f"\nHoles (bolted housing, {len(rows)} holes on {len(rows) // 4} parts; a hole is shifted beyond "
          f"{tol_hole_mm:g} mm of the nominal):\n")
    print("| hole as built | holes | reported ok / shifted / missing / not inspected | correct verdict "
          "| position error of the measured centre median / max [mm] | diameter read large by median [mm] |")
    print("|---|---:|---:|---:|---:|---:|")
    for truth in ["ok", *(f"shifted {x:g} mm" for x in HOLE_SHIFTS_MM), "missing"]:
        sel = [r for r in rows if r["truth"] == truth]
        if not sel:
            continue
        counts = " / ".join(str(sum(r["reported"] == k for r in sel)) for k in ("ok", "shifted", "missing", "not_inspected"))
        right = sum((r["reported"] in ("shifted", "missing")) == r["should_fail"] for r in sel)
        pe = [r["pos_err_mm"] for r in sel if r["pos_err_mm"] is not None]
        de = [r["dia_err_mm"] for r in sel if r["dia_err_mm"] is not None]
        print(f"| {truth} | {len(sel)} | {counts} | {right}/{len(sel)} | "
              + (f"{np.median(pe):.3f} / {max(pe):.3f}" if pe else "–") + " | "
              + (f"{np.median(de):+.2f}" if de else "–") + " |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--parts", nargs="*", default=["door", "housing", "sloped_plate", "stepped_bracket",
                                                    "convex_shell", "dome", "pipe_along"])
    ap.add_argument("--seeds", type=int, default=5, help="defective parts per part type (plus one defect-free)")
    ap.add_argument("--tolerance-mm", type=float, default=0.2)
    ap.add_argument("--hole-parts", type=int, default=10, help="bolted housings with a hole moved or missing")
    args = ap.parse_args()
    tol = args.tolerance_mm * 1e-3
    log = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    results = {}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        cases = case_cells(Path(d))
        for k, name in enumerate(args.parts):
            cell, doc = _task(name, cases)
            results[name] = run_part(name, cell, doc, args.seeds, tol, 1000 + k, log)
    holes = run_holes(cell_model.load(), args.hole_parts, tol, log) if args.hole_parts else []
    rows = [r for v in results.values() for r in v["rows"]]
    cell = cell_model.load()
    sc = cell.config.scanner
    n_parts = sum(v["parts"] + v["clean"] for v in results.values())
    print(f"## Defect detection on {n_parts} seeded as-built parts ({len(rows)} defects; tolerance "
          f"{args.tolerance_mm:g} mm; scanner noise σ {sc.sigma_at_near_m * 1e6:.0f}-{sc.sigma_at_far_m * 1e6:.0f} µm "
          f"over the range; "
          f"{time.perf_counter() - t0:.0f} s)\n")
    print("Detection rate (found / defects) by depth and diameter:\n")
    print("| depth [mm] | " + " | ".join(f"Ø {d:g} mm" for d in DIAMETERS_MM) + " |")
    print("|---:|" + "---:|" * len(DIAMETERS_MM))
    for depth in DEPTHS_MM:
        cells = []
        for dia in DIAMETERS_MM:
            sel = [r for r in rows if r["depth_mm"] == depth and r["diameter_mm"] == dia]
            cells.append(f"{sum(r['found'] for r in sel)}/{len(sel)}" if sel else "–")
        note = " (within tolerance: not a defect)" if depth * 1e-3 <= tol else ""
        print(f"| {depth:g}{note} | " + " | ".join(cells) + " |")
    print("\nError of the defects found (reported − true; size: reported extent against the width of the "
          "profile beyond the tolerance):\n")
    print("| depth [mm] | found | depth error mean ± sd [mm] | worst [mm] | size error mean ± sd [mm] "
          "| position error median / max [mm]: held / weakly held |")
    print("|---:|---:|---:|---:|---:|---:|")
    for depth in DEPTHS_MM:
        f = [r for r in rows if r["depth_mm"] == depth and r["found"]]
        if not f:
            print(f"| {depth:g} | 0 | – | – | – | – |")
            continue
        de = np.array([r["depth_err_mm"] for r in f])
        se = np.array([r["size_err_mm"] for r in f])

        def loc(sel: list) -> str:
            x = np.array([r["loc_err_mm"] for r in sel])
            return f"{np.median(x):.1f} / {x.max():.1f}" if len(x) else "–"
        print(f"| {depth:g} | {len(f)} | {de.mean():+.3f} ± {de.std():.3f} | {de[np.argmax(np.abs(de))]:+.3f} "
              f"| {se.mean():+.2f} ± {se.std():.2f} | {loc([r for r in f if not r['weakly_held']])} : "
              f"{loc([r for r in f if r['weakly_held']])} |")
    print("\nFalse alarms and coverage per part type:\n")
    print("| part | defect-free parts | false alarms on them | defective parts | false alarms on them "
          "| region covered |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, v in results.items():
        print(f"| {name} | {v['clean']} | {v['clean_alarms']} | {v['parts']} | {v['alarms']} | {v['inspected']:.1%} |")
    print("\nSmallest depth found in at least 95 % of the trials at it and at every greater depth, per diameter:\n")
    print("| diameter [mm] | smallest depth [mm] | trials (it and deeper) | found |")
    print("|---:|---:|---:|---:|")
    for dia in DIAMETERS_MM:
        best = None
        for depth in sorted(DEPTHS_MM, reverse=True):
            sel = [r for r in rows if r["diameter_mm"] == dia and r["depth_mm"] >= depth]
            if sel and np.mean([r["found"] for r in sel]) >= 0.95 and depth * 1e-3 > tol:
                best = (depth, len(sel), np.mean([r["found"] for r in sel]))
            else:
                break
        print(f"| {dia:g} | " + (f"{best[0]:g} | {best[1]} | {best[2]:.0%} |" if best else "– | | |"))
    if holes:
        print_holes(holes, ins.InspectionSpec().hole_position_tolerance_m * 1e3)


if __name__ == "__main__":
    main()
