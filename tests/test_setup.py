"""The install: the lock covers pyproject.toml, and a missing or broken lock is a clear setup error."""
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements" / "lock.txt"


def _locked() -> dict[str, str]:
    pins = {}
    for line in LOCK.read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9_.\-\[\]]+)==([^\s;\\]+)", line)
        if m:
            pins[canonicalize_name(m.group(1).split("[")[0])] = m.group(2)
    return pins


def test_the_lock_pins_every_requirement_of_pyproject_inside_its_range_with_hashes():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = list(project["dependencies"])
    for extra in ("test", "dev"):
        wanted += project["optional-dependencies"][extra]
    pins = _locked()
    for spec in wanted:
        req = Requirement(spec)
        name = canonicalize_name(req.name)
        assert name in pins, f"{name} is not in the lock: run `make lock`"
        assert req.specifier.contains(pins[name], prereleases=True), f"{name}=={pins[name]} outside {req.specifier}"
    # the build backend is locked too (the editable install runs without build isolation)
    assert {"setuptools", "wheel"} <= set(pins)
    text = LOCK.read_text()
    assert text.count("==") == len(pins) and text.count("--hash=sha256:") >= len(pins)


def _setup_copy(tmp_path: Path) -> Path:
    (tmp_path / "scripts").mkdir()
    shutil.copy(ROOT / "scripts" / "setup.sh", tmp_path / "scripts" / "setup.sh")
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    (tmp_path / "requirements").mkdir()
    return tmp_path


def test_a_missing_lock_is_a_setup_error_naming_the_command_that_regenerates_it(tmp_path):
    root = _setup_copy(tmp_path)
    proc = subprocess.run(["bash", str(root / "scripts" / "setup.sh")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3
    assert "requirements/lock.txt is missing" in proc.stderr and "make lock" in proc.stderr
    assert not (root / ".venv").exists()


def test_a_lock_without_hashes_or_exact_versions_is_refused(tmp_path):
    root = _setup_copy(tmp_path)
    (root / "requirements" / "lock.txt").write_text("numpy>=2\nscipy\n")
    proc = subprocess.run(["bash", str(root / "scripts" / "setup.sh")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3 and "not a hashed lock" in proc.stderr and "make lock" in proc.stderr
