"""The app as a process: `--self-test`, a SIGKILL mid-session and recovery, project round trip."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from tests.ui.conftest import gui_problem

pytestmark = [pytest.mark.timeout(120)]


@pytest.fixture
def app_env(tmp_path):
    problem = gui_problem()
    if problem:
        pytest.skip(problem)
    env = dict(os.environ)
    env["XDG_DATA_HOME"] = str(tmp_path / "data")
    env["XDG_CONFIG_HOME"] = str(tmp_path / "config")
    env.pop("WRINKLES_TEST_DRAW", None)
    env.pop("WRINKLES_TEST_REPORT", None)
    return env


def test_self_test_exits_0_and_writes_a_png(app_env, tmp_path):
    out = tmp_path / "shot.png"
    run = subprocess.run([sys.executable, "-m", "app", "gui", "--self-test", str(out)], env=app_env,
                         capture_output=True, text=True, timeout=100)
    assert run.returncode == 0, run.stderr
    assert "self-test ok" in run.stdout
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sigkill_mid_session_then_restart_recovers_every_stroke(app_env, tmp_path):
    first = subprocess.Popen([sys.executable, "-m", "app", "gui"], env={**app_env, "WRINKLES_TEST_DRAW": "2"},
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 90
        line = ""
        while time.monotonic() < deadline:
            line = first.stdout.readline()
            if line.startswith("drawn") or not line:
                break
        assert line.startswith("drawn 2 "), f"first run did not draw: {line!r} {first.poll()}"
        drawn_ids = line.split()[2].split(",")
        os.kill(first.pid, signal.SIGKILL)
        first.wait(10)
    finally:
        if first.poll() is None:
            first.kill()
    report = tmp_path / "report.json"
    second = subprocess.run([sys.executable, "-m", "app", "gui"], capture_output=True, text=True, timeout=100,
                            env={**app_env, "WRINKLES_AUTO_RECOVER": "1", "WRINKLES_TEST_REPORT": str(report)})
    assert second.returncode == 0, second.stderr
    doc = json.loads(report.read_text())
    assert doc["recovered"] is True
    assert [s["id"] for s in doc["strokes"]] == drawn_ids
    assert all(len(s["points"]) > 10 for s in doc["strokes"])
    kept = list((tmp_path / "data").rglob("recovered-*.wrinkles"))
    assert kept, "the crashed session's file is kept aside, not deleted"


def test_project_save_and_open_round_trip(window, tmp_path):
    from app.ui.project import ProjectError, read_project
    from app.ui.selftest import stroke_path
    from app.ui import synthetic

    points, pressures = stroke_path(window.viewport, samples=20)
    synthetic.pen_stroke(window.viewport, points, pressures)
    path = tmp_path / "face.wrinkles"
    assert window.save_to(path)
    doc, strokes = read_project(path)
    assert doc["face"] == "demo" and doc["statistics"] == "demo"
    assert [s.id for s in strokes.strokes] == [s.id for s in window.session.strokes]
    bad = tmp_path / "bad.wrinkles"
    bad.write_text("{nope")
    with pytest.raises(ProjectError, match="bad.wrinkles"):
        read_project(bad)
