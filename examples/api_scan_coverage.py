"""Plan a scan of a part of the demo door panel and read what the passes cover and why the rest is not.

    .venv/bin/python examples/api_scan_coverage.py [--generations N]
"""
import argparse

from scancell.cell import model
from scancell.service.planning.plan import plan

ap = argparse.ArgumentParser()
ap.add_argument("--generations", type=int, default=10)
args = ap.parse_args()

cell = model.load()
task = {"task_id": "api-scan",
        "waypoints": {"scan": {"region": {"bounds_m": [[0.05, -0.12], [0.25, 0.12]]}, "coverage": 0.6}},
        "end": "start", "optimizer": {"population": 12, "generations": args.generations}}
result = plan(task, cell)
scan = result.scan
if scan is None:
    raise SystemExit("a scan task's result has a scan summary; this one has none")
print(f"{scan.pass_count} passes at {scan.standoff_m * 1e3:.0f} mm standoff cover {scan.coverage:.1%} of "
      f"{scan.region_area_m2 * 1e4:.0f} cm² (required {scan.required_coverage:.0%})")
for cause, share in scan.uncovered.items():
    print(f"  not covered, {cause}: {share['fraction']:.1%}")
best = result.candidates[result.recommended]
for p, v, fig in zip(scan.passes, best.pass_speeds_m_s, scan.report):
    print(f"  pass {p.index}: {p.length_m * 1e3:.0f} mm at {v * 1e3:.1f} mm/s, path within "
          f"{fig.path_deviation_m * 1e3:.3f} mm, speed within ±{fig.speed_variation:.2%}")
