"""The version is written once (`app.__version__`); every other place that names it agrees."""

from __future__ import annotations

import importlib.metadata
import re
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

from app import __version__

REPO = Path(__file__).resolve().parent.parent


def test_version_is_semantic():
    assert re.fullmatch(r"\d+\.\d+\.\d+", __version__)


def test_pyproject_reads_the_version_from_the_package():
    tomllib = pytest.importorskip("tomllib")
    project = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    assert "version" not in project["project"]
    assert "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "app.__version__"}


def test_installed_metadata_matches():
    try:
        installed = importlib.metadata.version("wrinkle-studio")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("wrinkle-studio is not installed (run scripts/setup.sh)")
    assert installed == __version__, "the installed metadata is stale: run scripts/setup.sh again"


def test_metainfo_latest_release_is_the_version():
    metainfo = REPO / "packaging" / "linux" / "studio.wrinkle.WrinkleStudio.metainfo.xml"
    releases = ElementTree.parse(metainfo).getroot().find("releases")
    assert releases is not None and releases[0].get("version") == __version__


def test_changelog_latest_release_is_the_version():
    text = (REPO / "CHANGELOG.md").read_text(encoding="utf-8")
    headings = re.findall(r"^## \[([^\]]+)\]", text, flags=re.MULTILINE)
    assert headings[0] == "Unreleased"
    assert headings[1] == __version__
