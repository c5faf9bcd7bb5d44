"""Landmarks files: valid 2D and 3D files, every malformed one refused naming the file, and
written landmarks that read back (bad ones write nothing)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.engine.landmarks import LANDMARK_NAMES, LandmarkError, read_landmarks, write_landmarks
from tests.conftest import LPS_UV, write_file


def _lm_doc(dim: int = 3) -> dict:
    base = {
        "eye_outer_L": [3.0, 2.0, 0.0], "eye_inner_L": [1.0, 2.1, 0.5], "eye_inner_R": [-1.0, 2.1, 0.5],
        "eye_outer_R": [-3.0, 2.0, 0.0], "nose_tip": [0.0, 0.0, 2.0], "mouth_L": [1.5, -2.0, 0.8],
        "mouth_R": [-1.5, -2.0, 0.8], "chin": [0.0, -4.0, 0.6],
    }  # fmt: skip
    return {k: v[:dim] for k, v in base.items()}


def test_read_landmarks_valid_files(tmp_path):
    for dim in (2, 3):
        got = read_landmarks(write_file(tmp_path / f"lm{dim}.json", {**_lm_doc(dim), "note": "x"}))
        assert set(got) == set(LANDMARK_NAMES)
        assert all(v.shape == (dim,) and v.dtype == np.float64 for v in got.values())
    lps = read_landmarks(LPS_UV)
    assert lps["eye_outer_L"][0] > lps["eye_outer_R"][0] and lps["chin"][1] < lps["nose_tip"][1]


def _nan_chin(d):
    d["chin"] = [float("nan"), 1.0, 2.0]


def _collinear(d):
    for i, k in enumerate(d):
        d[k] = [float(i), 2.0 * i, -float(i)]


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.pop("chin"), "face.json: landmark 'chin' is missing"),
        (_collinear, "face.json: landmarks are collinear"),
        (lambda d: d.update(chin=[1.0, 2.0]), "face.json: landmarks mix 2D and 3D points"),
        (lambda d: d.update(nose_tip=[1.0]), "face.json: landmark 'nose_tip' has 1 coordinates"),
        (lambda d: d.update(nose_tip="tip"), "face.json: landmark 'nose_tip' must be a list"),
        (lambda d: d.update(nose_tip=[1, "a", 2]), "face.json: landmark 'nose_tip' must hold numbers"),
        (lambda d: [d.__setitem__(k, [1.0, 1.0, 1.0]) for k in d], "at the same point"),
    ],
)
def test_read_landmarks_errors(tmp_path, edit, message):
    doc = _lm_doc(3)
    edit(doc)
    with pytest.raises(LandmarkError) as exc:
        read_landmarks(write_file(tmp_path / "face.json", doc))
    assert message in str(exc.value)
    assert isinstance(exc.value, ValueError)


def test_read_landmarks_nan_and_bad_json(tmp_path):
    doc = _lm_doc(3)
    _nan_chin(doc)
    with pytest.raises(LandmarkError, match="face.json: landmark 'chin' is not finite"):
        read_landmarks(write_file(tmp_path / "face.json", json.dumps(doc)))
    with pytest.raises(LandmarkError, match="face.json: not valid JSON"):
        read_landmarks(write_file(tmp_path / "face.json", "{"))
    with pytest.raises(LandmarkError, match="face.json: landmarks must be a JSON object"):
        read_landmarks(write_file(tmp_path / "face.json", "[1, 2]"))
    with pytest.raises(LandmarkError, match="cannot read"):
        read_landmarks(tmp_path / "missing.json")
    collinear_2d = {k: [0.1 * i, 0.2 * i] for i, k in enumerate(LANDMARK_NAMES)}
    with pytest.raises(LandmarkError, match="collinear"):
        read_landmarks(write_file(tmp_path / "face.json", collinear_2d))


def test_written_landmarks_read_back_and_bad_ones_write_nothing(tmp_path, anchor_marks):
    path = tmp_path / "marks.json"
    write_landmarks(path, anchor_marks)
    back = read_landmarks(path)
    assert all(np.array_equal(back[n], anchor_marks[n]) for n in LANDMARK_NAMES)
    partial = {n: p for n, p in anchor_marks.items() if n != "chin"}
    with pytest.raises(LandmarkError, match="other.json: landmark 'chin' is missing"):
        write_landmarks(tmp_path / "other.json", partial)
    assert not (tmp_path / "other.json").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["marks.json"]
