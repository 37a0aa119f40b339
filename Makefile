# The README's two commands. Each does its own set-up (scripts/setup.sh) first.
.PHONY: demo test quick lint bench setup paper lock test-latest burn

setup:
	@bash scripts/setup.sh

demo: setup
	.venv/bin/scancell demo --out out/demo

paper: setup
	.venv/bin/scancell paper --out out/paper

# two pytest workers, one per core, each taking whole files (a file's module fixtures are set up once);
# the 20 slowest tests are listed at the end of every run
PYTEST = .venv/bin/python -m pytest -q -n 2 --dist loadfile --durations=20

test: lint
	@bash scripts/setup.sh --browser
	$(PYTEST)

# the lock: every transitive package of pyproject.toml (with the test and dev extras and the build
# backend) at exact versions with hashes, for Python 3.11 on Linux; setup, CI and the Dockerfile install it
lock:
	@test -x .venv/bin/uv || (bash scripts/setup.sh)
	.venv/bin/uv pip compile pyproject.toml requirements/build.in --extra test --extra dev --generate-hashes \
	  --python-version 3.11 --python-platform x86_64-manylinux_2_35 --upgrade -o requirements/lock.txt

# the suite against the newest versions pyproject.toml's ranges allow (not in CI): drift found by a command
test-latest:
	@bash scripts/setup.sh --browser --latest
	@echo "[test-latest] versions under test: .venv-latest/versions.txt"
	.venv-latest/bin/python -m pytest -q -n 2 --dist loadfile --durations=20

# the suite with both cores burnt by two extra busy processes (the suite must hold on a busy machine)
burn: lint
	@bash scripts/setup.sh --browser
	bash scripts/burn.sh $(PYTEST)

# the tests without the long end-to-end cases (marked slow)
quick: lint
	$(PYTEST) -m "not slow"

lint: setup
	.venv/bin/python -m ruff check cell service scanner_sim schemas robot tests benchmarks examples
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
	.venv/bin/python benchmarks/bench_detection.py
	.venv/bin/python benchmarks/bench_threads.py
	.venv/bin/python benchmarks/bench_signing.py
	.venv/bin/python benchmarks/bench_recording.py
	.venv/bin/python benchmarks/bench_reuse.py
	.venv/bin/python benchmarks/bench_adapt.py
	.venv/bin/python benchmarks/bench_cycle.py
	.venv/bin/python benchmarks/bench_ec66.py
