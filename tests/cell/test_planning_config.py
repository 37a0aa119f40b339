"""One source of the planning configuration: the documented defaults, the cell file, a task's overrides."""
import pytest

from scancell.cell.config import DEFAULT_CELL, OptimizerConfig, PlanningConfig, load_cell, parse_cell, read_yaml
from scancell.service.planning.optimize import Algorithm, OptimizerSettings
from scancell.service.planning.path_planning import PlannerSettings


def test_the_default_cell_states_the_documented_defaults():
    """The shipped cell file and the dataclass defaults agree: no second set of defaults hides anywhere."""
    assert load_cell().planning == PlanningConfig()


def test_a_cell_without_a_planning_section_gets_the_defaults(cell):
    doc = read_yaml(DEFAULT_CELL)
    doc.pop("planning")
    cfg = parse_cell(doc).planning
    assert cfg == PlanningConfig()
    s = PlannerSettings.from_cell(cell)
    assert s.time_budget_s == cfg.rrt_time_budget_s and s.clearance_m == pytest.approx(
        cell.config.collision_margin_m + cfg.planning_slack_m)


def test_a_task_overrides_the_cell_s_optimiser_settings():
    cfg = OptimizerConfig().merged({"generations": 3, "algorithm": "weighted", "weights": [1, 0, 0]})
    s = OptimizerSettings.of(cfg)
    assert (s.population, s.generations, s.algorithm, s.weights) == (40, 3, Algorithm.WEIGHTED, (1.0, 0.0, 0.0))
    assert OptimizerConfig().merged(None) == OptimizerConfig()
