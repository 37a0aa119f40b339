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

