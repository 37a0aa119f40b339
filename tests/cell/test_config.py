import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from scancell.cell import model as cell_model
from scancell.cell.config import DEFAULT_CELL, load_cell, parse_cell
from scancell.cell.errors import CellConfigError


def default_doc():
    return yaml.safe_load(DEFAULT_CELL.read_text())


def test_default_cell_loads(cell):
    assert cell.cell_id == "cell1"
    assert cell.workpiece.name == "door_panel"
    assert cell.pin_model.nq == 6
    assert cell.config.scanner.measuring_range_m[0] < cell.config.scanner.standoff_m


@pytest.mark.parametrize("mutate,field,words", [
    (lambda d: d.pop("scanner"), "(root)", "scanner"),
    (lambda d: d["scanner"].update(profile_rate_hz=-5), "scanner.profile_rate_hz", "minimum"),
    (lambda d: d["scanner"].update(points_per_profile="many"), "scanner.points_per_profile", "integer"),
    (lambda d: d["scanner"].update(measuring_range_m=[0.3, 0.1]), "scanner.measuring_range_m", "less than"),
    (lambda d: d["scanner"].update(standoff_m=0.5), "scanner.standoff_m", "outside"),
    (lambda d: d["robot"]["X_WB"].update(quaternion=[0, 0, 0, 0]), "robot.X_WB", "non-zero"),
    (lambda d: d["robot"]["X_WB"].update(position=[0, 0]), "robot.X_WB.position", "short"),
    (lambda d: d["robot"].update(description="ur5"), "robot.description", "unknown robot"),
    (lambda d: d["workpiece"].update(source="nowhere.stl"), "workpiece.source", "does not exist"),
    (lambda d: d["workpiece"].update(source="part.step"), "workpiece.source", "neither"),
    (lambda d: d["table"].update(size=[1, 1, -0.05]), "table.size[2]", "minimum"),
    (lambda d: d.update(colour="red"), "(root)", "colour"),
    (lambda d: d.update(fixtures=[{"name": "a", "center": [0, 0, 0], "size": [1, 1, 1]}] * 2), "fixtures", "unique"),
])
def test_bad_cell_names_the_field(mutate, field, words):
    doc = default_doc()
    mutate(doc)
    with pytest.raises(CellConfigError) as exc:
        parse_cell(doc, "test.yaml")
    assert exc.value.field == field
    assert words in str(exc.value)


def test_bad_yaml_file(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("cell_id: [unclosed\n")
    with pytest.raises(CellConfigError, match="not valid YAML"):
        load_cell(p)
    with pytest.raises(CellConfigError, match="cannot read"):
        load_cell(tmp_path / "missing.yaml")


def test_user_mesh_workpiece(tmp_path):
    import open3d as o3d

    box = o3d.geometry.TriangleMesh.create_box(0.2, 0.1, 0.05)
    box.compute_triangle_normals()
    o3d.io.write_triangle_mesh(str(tmp_path / "bracket.stl"), box)
    doc = default_doc()
    doc["workpiece"]["source"] = "bracket.stl"
    cell = cell_model.build(parse_cell(doc, str(tmp_path / "c.yaml"), tmp_path))
    assert cell.workpiece.name == "bracket"
    assert np.allclose(cell.workpiece.bounds[1] - cell.workpiece.bounds[0], [0.2, 0.1, 0.05])


def test_mesh_in_millimetres_is_refused(tmp_path):
    import open3d as o3d

    box = o3d.geometry.TriangleMesh.create_box(200.0, 100.0, 50.0)
    o3d.io.write_triangle_mesh(str(tmp_path / "mm.ply"), box)
    doc = default_doc()
    doc["workpiece"]["source"] = str(tmp_path / "mm.ply")
    with pytest.raises(CellConfigError, match="scale"):
        cell_model.from_document(doc)
    doc["workpiece"]["scale"] = 0.001
    assert cell_model.from_document(doc).workpiece.bounds[1][0] == pytest.approx(0.2)


def test_model_is_immutable(cell):
    with pytest.raises(dataclasses.FrozenInstanceError):
        cell.config = None
    with pytest.raises(ValueError):
        cell.X_WB[0, 0] = 2.0
    with pytest.raises(ValueError):
        cell.workpiece.vertices[0, 0] = 1.0


def test_committed_urdf_is_generated_from_the_yaml(cell):
    committed = (Path(__file__).resolve().parents[2] / "cell" / "robots" / "ec66.urdf").read_text()
    assert committed == cell.urdf, "regenerate with: scancell urdf > cell/robots/ec66.urdf"


def test_pinocchio_geometry_matches_capsules(cell):
    # every capsule is a cylinder and two spheres in the URDF; plus the scanner box
    n_caps = len(cell.robot.capsules)
    assert len(cell.pin_geometry.geometryObjects) == 3 * n_caps + 1


def test_workpiece_is_closed():
    import open3d as o3d

    from scancell.cell.workpiece import door_panel

    wp = door_panel()
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(wp.vertices)),
                                     o3d.utility.Vector3iVector(np.array(wp.triangles)))
    assert mesh.is_watertight() and mesh.get_volume() > 0.005
    lo, hi = wp.bounds
    assert lo[2] == 0.0 and 0.05 < hi[2] < 0.1
