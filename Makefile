# The README's two commands. Each does its own set-up (scripts/setup.sh) first.
.PHONY: demo test quick lint bench setup paper

setup:
	@bash scripts/setup.sh

demo: setup
	.venv/bin/scancell demo --out out/demo

paper: setup
	.venv/bin/scancell paper --out out/paper

test: lint
	@bash scripts/setup.sh --browser
	.venv/bin/python -m pytest -q

# the tests without the long end-to-end cases (marked slow)
quick: lint
	.venv/bin/python -m pytest -q -m "not slow"

lint: setup
	.venv/bin/python -m ruff check cell service scanner_sim schemas tests benchmarks examples
	bash scripts/typecheck.sh

bench: setup
	.venv/bin/python benchmarks/bench_cell.py
	.venv/bin/python benchmarks/bench_collision.py
	.venv/bin/python benchmarks/bench_nsga2.py
	.venv/bin/python benchmarks/bench_knots.py
	.venv/bin/python benchmarks/bench_planning.py
	.venv/bin/python benchmarks/bench_scaling.py
	.venv/bin/python benchmarks/bench_service.py
	.venv/bin/python benchmarks/bench_sim.py
	.venv/bin/python benchmarks/bench_scan_quality.py
	.venv/bin/python benchmarks/bench_views.py
	.venv/bin/python benchmarks/bench_threads.py
	.venv/bin/python benchmarks/bench_signing.py
	.venv/bin/python benchmarks/bench_recording.py
