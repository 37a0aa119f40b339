import numpy as np
import pytest

from scancell.cell import model as cell_model
from scancell.cell.config import CELL_DIR, read_yaml

PAPER = read_yaml(CELL_DIR / "reference" / "paper.yaml")
# The seed paper's Table 2: 13 joint-space via-points (rad, controller convention).
PAPER_VIA_POINTS = np.array(PAPER["via_points_rad"], dtype=float)


@pytest.fixture(scope="session")
def cell():
    return cell_model.load()


@pytest.fixture()
def ws(cell):
    return cell.workspace()


@pytest.fixture()
def rng():
    return np.random.default_rng(20261212)


@pytest.fixture(scope="session")
def paper_problem(cell):
    from scancell.service.reports import paper

    return paper.problem(cell)



# The longest files first: two workers each take whole files (make test: -n 2 --dist loadfile), so the
# long end-to-end files start at once and the short ones fill in around them (the run then lasts about
# half the work, not the work of whichever long file happened to come last).
LONGEST_FIRST = ("tests/service/console/test_browser.py", "tests/scanner_sim/test_scanner.py",
                 "tests/service/adapters/test_cell_system.py",
                 "tests/service/test_cli.py", "tests/service/test_trust_chain.py",
                 "tests/service/adapters/test_deployment.py", "tests/service/planning/test_optimize.py",
                 "tests/service/test_security.py", "tests/cell/geometry/test_views.py",
                 "tests/scanner_sim/test_robot.py", "tests/service/adapters/test_zenoh_service.py")


def pytest_collection_modifyitems(config, items):
    rank = {path: i for i, path in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::", 1)[0], len(rank)))
