"""The face grid template (paper §4.1): the default template is consistent, mirror symmetric and
anatomically laid out; bad template files are refused naming the file and the problem."""

from __future__ import annotations

import hashlib
from importlib import resources

import numpy as np
import pytest

from app.engine.placement import identity_placement
from app.engine.template import MASKED_REGIONS, REGIONS, TemplateError, default_template, load_template
from tests.conftest import regions_near, small_template_doc, write_file

# ----------------------------------------------------------------------------- the default template


def test_default_template_loads_and_is_consistent():
    t = default_template()
    assert (t.id, t.version) == ("default-v1", 1)
    assert 8 <= t.rows <= 16 and 8 <= t.cols <= 14
    assert t.vertices.shape == (t.rows + 1, t.cols + 1, 2)
    assert t.regions.shape == t.masked.shape == (t.rows, t.cols)
    raw = resources.files("app.engine").joinpath("templates", "default-v1.json").read_bytes()
    assert t.sha256 == hashlib.sha256(raw).hexdigest()
    labels = set(t.regions.ravel())
    assert labels <= set(REGIONS) | set(MASKED_REGIONS)
    for needed in ("forehead", "glabella", "crowsfeet_L", "crowsfeet_R", "nasolabial_L",
                   "nasolabial_R", "cheek_L", "cheek_R", "chin", "neck", "eye_L", "eye_R",
                   "nose", "mouth"):  # fmt: skip
        assert needed in labels
    assert np.array_equal(t.masked, np.isin(t.regions, MASKED_REGIONS))
    assert identity_placement(t).non_convex_cells().size == 0
    assert np.all((t.vertices > 0) & (t.vertices < 1))
    # cell ids are row-major, row 0 at the top (largest v)
    cr = t.cell_regions()
    assert len(cr) == t.rows * t.cols
    for r in range(t.rows):
        for c in range(t.cols):
            expect = "masked" if t.masked[r, c] else t.regions[r, c]
            assert cr[r * t.cols + c] == expect
    assert cr[0] != "masked" and t.vertices[0, 0, 1] > t.vertices[-1, 0, 1]
    assert "forehead" in cr[: t.cols] and "neck" in cr[-t.cols :]
    # every region that takes statistics has a reasonable area (a few % of a face at most)
    assert t.masked.sum() < 0.15 * t.n_cells


def test_default_template_is_mirror_symmetric():
    t = default_template()
    mirrored = np.array(t.vertices[:, ::-1])
    mirrored[..., 0] = 1.0 - mirrored[..., 0]
    assert np.allclose(mirrored, t.vertices, atol=1e-9)
    swap = {"L": "R", "R": "L"}
    for r in range(t.rows):
        for c in range(t.cols):
            lab = str(t.regions[r, c])
            other = str(t.regions[r, t.cols - 1 - c])
            if lab.endswith(("_L", "_R")):
                assert other == lab[:-1] + swap[lab[-1]]
            else:
                assert other == lab
    for name, (u, v) in t.anchors.items():
        twin = name[:-1] + swap[name[-1]] if name.endswith(("_L", "_R")) else name
        assert t.anchors[twin] == pytest.approx((1.0 - u, v))


def test_anchors_sit_in_cells_of_their_kind():
    t = default_template()
    p = identity_placement(t)
    a = t.anchors
    assert a["eye_outer_L"][0] > a["eye_inner_L"][0] > a["eye_inner_R"][0] > a["eye_outer_R"][0]
    assert a["mouth_L"][0] > a["mouth_R"][0]
    for side in "LR":
        outer = regions_near(p, a[f"eye_outer_{side}"])
        inner = regions_near(p, a[f"eye_inner_{side}"])
        assert f"eye_{side}" in outer and f"crowsfeet_{side}" in outer
        assert f"eye_{side}" in inner and "nose" in inner
        mouth = regions_near(p, a[f"mouth_{side}"])
        assert "mouth" in mouth and f"nasolabial_{side}" in mouth
    assert regions_near(p, a["nose_tip"], 1e-3) == {"nose"}
    assert "chin" in regions_near(p, a["chin"])


def test_regions_are_anatomically_placed():
    t = default_template()
    centres = identity_placement(t).cell_centres()
    a = t.anchors
    eye_v = max(a["eye_inner_L"][1], a["eye_outer_L"][1])

    def cells(label):
        return centres[t.regions == label]

    assert np.all(cells("forehead")[:, 1] > eye_v + 0.05)
    gl = cells("glabella")
    assert np.all((gl[:, 0] > a["eye_inner_R"][0]) & (gl[:, 0] < a["eye_inner_L"][0]))
    assert np.all(gl[:, 1] > eye_v) and np.all(gl[:, 1] < cells("forehead")[:, 1].min())
    assert np.all(cells("nose")[:, 1] >= a["nose_tip"][1] - 0.02)
    for side, sign in (("L", 1), ("R", -1)):
        cf = cells(f"crowsfeet_{side}")
        assert np.all(sign * (cf[:, 0] - a[f"eye_outer_{side}"][0]) > 0)
        assert np.all(np.abs(cf[:, 1] - a[f"eye_outer_{side}"][1]) < 0.05)
        nl = cells(f"nasolabial_{side}")
        assert np.all((nl[:, 1] < a["nose_tip"][1] + 0.01) & (nl[:, 1] > a[f"mouth_{side}"][1] - 0.03))
        assert np.all(sign * (nl[:, 0] - 0.5) > 0)
        assert np.all(cells(f"brow_{side}")[:, 1] > eye_v)
    assert np.all(cells("upper_lip")[:, 1] > a["mouth_L"][1])
    assert np.all(cells("lower_lip")[:, 1] < a["mouth_L"][1])
    assert np.all(cells("neck")[:, 1] < a["chin"][1])


# ----------------------------------------------------------------------------- template files


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.update(version=2), "version 2"),
        (lambda d: d.update(format="something"), "not a template file"),
        (lambda d: d.update(rows=4), "\"vertices\" has shape"),
        (lambda d: d["vertices"][1].pop(), "\"vertices\""),
        (lambda d: d["regions"].pop(), "\"regions\""),
        (lambda d: d["masked"][0].__setitem__(0, 1), "\"masked\""),
        (lambda d: d["masked"][1].__setitem__(1, False), "labelled nose but not masked"),
        (lambda d: d["anchors"].pop("chin"), "'chin' is missing"),
        (lambda d: d["anchors"].update(chin="x"), "'chin'"),
        (lambda d: d["vertices"][1].__setitem__(1, [0.9, 0.1]), "folded"),
        (lambda d: d.update(id=""), "\"id\""),
    ],
)
def test_bad_template_files_are_refused_with_a_clear_message(tmp_path, edit, message):
    doc = small_template_doc()
    edit(doc)
    path = write_file(tmp_path / "bad_template.json", doc)
    with pytest.raises(TemplateError) as exc:
        load_template(path)
    assert "bad_template.json" in str(exc.value) and message in str(exc.value)


def test_template_file_that_is_not_json(tmp_path):
    with pytest.raises(TemplateError, match=r"broken\.json: not a valid JSON"):
        load_template(write_file(tmp_path / "broken.json", "{ nope"))
    with pytest.raises(TemplateError, match="cannot read"):
        load_template(tmp_path / "absent.json")
