"""References in the repository are self-contained.

Code, help texts, messages and docs cite the paper ("paper §5.2", "paper Eq. 1") or a section
of `docs/method.md` ("method §" and its number, a range spelled with both ends in full), never
a document outside the repository and never a bare section sign, whose numbering would be
anyone's guess. The files checked are the tracked `.py`, `.md`, `.toml` and `.json` files;
`CHANGELOG.md` is history and may quote old wording.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
METHOD = REPO / "docs" / "method.md"
SUFFIXES = (".py", ".md", ".toml", ".json")
HISTORY = ("CHANGELOG.md",)

OUTSIDE_DOCUMENT = "SP" + "EC"
"""The name of the design document that is not part of the repository (spelled in two parts so
that this file does not contain it)."""

SIGN = "\u00a7"
BARE_SIGN = re.compile(rf"(?<!paper\s)(?<!method\s){SIGN}", re.IGNORECASE)
"""A section sign that does not follow "paper" or "method" and one space or line break."""

NUMBER = r"(\d+)(?:\.(\d+))?"
METHOD_REFERENCE = re.compile(rf"method\s{SIGN}{NUMBER}(?:\s*[–-]\s*{NUMBER})?", re.IGNORECASE)
"""A method section, or a range of them (both ends are checked)."""

SECTION = re.compile(r"^## (\d+)\. \S", re.MULTILINE)
SUBSECTION = re.compile(r"^### (\d+)\.(\d+) \S", re.MULTILINE)


def tracked_files() -> list[Path]:
    """The tracked files with a checked suffix (those present in the working tree)."""
    try:
        listing = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip(f"{REPO} is not a git checkout: its tracked files are unknown")
    names = [name for name in listing.decode("utf-8").split("\0") if name.endswith(SUFFIXES)]
    return [REPO / name for name in names if (REPO / name).is_file()]


def checked_text(include_history: bool) -> list[tuple[str, str]]:
    """`(path relative to the repository, text)` of every checked file."""
    out = []
    for path in tracked_files():
        name = path.relative_to(REPO).as_posix()
        if include_history or name not in HISTORY:
            out.append((name, path.read_text(encoding="utf-8", errors="replace")))
    return out


def locations(text: str, name: str, pattern: re.Pattern[str]) -> list[str]:
    """`name:line: text` of every match of `pattern` in `text`."""
    found = []
    for match in pattern.finditer(text):
        line = text.count("\n", 0, match.start()) + 1
        found.append(f"{name}:{line}: {text.splitlines()[line - 1].strip()[:100]}")
    return found


def report(found: list[str], problem: str) -> str:
    shown = "\n".join(found[:40])
    more = f"\n… and {len(found) - 40} more" if len(found) > 40 else ""
    return f"{len(found)} {problem}:\n{shown}{more}"


def method_sections() -> set[str]:
    """The section numbers of docs/method.md: "N" for `## N. Title`, "N.M" for `### N.M Title`."""
    text = METHOD.read_text(encoding="utf-8")
    return set(SECTION.findall(text)) | {f"{major}.{minor}" for major, minor in SUBSECTION.findall(text)}


@pytest.mark.xfail(strict=True, reason="references not converted yet")
def test_no_reference_to_the_outside_document():
    pattern = re.compile(OUTSIDE_DOCUMENT)
    found = [hit for name, text in checked_text(False) for hit in locations(text, name, pattern)]
    assert not found, report(found, f"mentions of '{OUTSIDE_DOCUMENT}' (cite the paper or docs/method.md)")


@pytest.mark.xfail(strict=True, reason="references not converted yet")
def test_no_bare_section_sign():
    found = [hit for name, text in checked_text(False) for hit in locations(text, name, BARE_SIGN)]
    assert not found, report(found, f"bare '{SIGN}' (write 'paper {SIGN}N' or 'method {SIGN}N')")


def test_method_references_exist():
    sections = method_sections()
    found = []
    for name, text in checked_text(True):
        for match in METHOD_REFERENCE.finditer(text):
            ends = [match.group(1, 2), match.group(3, 4)]
            missing = [f"{major}.{minor}" if minor else major for major, minor in ends
                       if major is not None and (f"{major}.{minor}" if minor else major) not in sections]
            if missing:
                line = text.count("\n", 0, match.start()) + 1
                found.append(f"{name}:{line}: {match.group(0)} (no section {', '.join(missing)} in docs/method.md)")
    assert not found, report(found, "references to sections docs/method.md does not have")


def test_method_sections_are_numbered_in_order():
    """Sections run 1, 2, 3, … and each one's subsections N.1, N.2, … under their own section."""
    text = METHOD.read_text(encoding="utf-8")
    headings = re.findall(r"^(##|###) (\d+)\.(\d*) ", text, re.MULTILINE)
    assert headings, "docs/method.md has no numbered sections"
    section, subsection = 0, 0
    for level, major, minor in headings:
        if level == "##":
            assert minor == "" and int(major) == section + 1, f"section {major}.{minor} follows section {section}"
            section, subsection = int(major), 0
        else:
            assert int(major) == section and int(minor) == subsection + 1, \
                f"subsection {major}.{minor} follows {section}.{subsection}"
            subsection = int(minor)


def test_the_checks_see_what_they_look_for():
    """The patterns catch what they must and let the allowed spellings through."""
    assert BARE_SIGN.search(f"see {SIGN}4.2") and BARE_SIGN.search(f"(paper {SIGN}4.1, {SIGN}4.4)")
    assert not BARE_SIGN.search(f"paper {SIGN}4.2, Paper {SIGN}5.1, method {SIGN}3 and paper\n{SIGN}6.1")
    match = METHOD_REFERENCE.search(f"method {SIGN}6.2–6.3).")
    assert match and match.group(1, 2, 3, 4) == ("6", "2", "6", "3")
    assert METHOD_REFERENCE.search(f"method {SIGN}1.").group(1, 2) == ("1", None)
    assert {"1", "1.1", "19"} <= method_sections()
