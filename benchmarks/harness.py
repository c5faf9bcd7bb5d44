"""Figures, timing and the registry of benchmark modules."""

from __future__ import annotations

import dataclasses
import gc
import importlib
import pkgutil
import statistics
import time
from typing import Callable, Iterable, Iterator


@dataclasses.dataclass
class Figure:
    """One measured figure beside its plain reference (SPEC §9 JSON line)."""

    name: str
    value: float
    unit: str
    reference: float | None
    target: float | None
    better: str = "lower"
    note: str = ""

    @property
    def ratio(self) -> float | None:
        if self.reference in (None, 0):
            return None
        return self.value / self.reference

    @property
    def ok(self) -> bool | None:
        if self.target is None:
            return None
        return self.value <= self.target if self.better == "lower" else self.value >= self.target

    def as_dict(self) -> dict:
        ratio = self.ratio
        return {"name": self.name, "value": round(self.value, 6), "unit": self.unit,
                "reference": None if self.reference is None else round(self.reference, 6),
                "ratio": None if ratio is None else round(ratio, 4), "target": self.target,
                "ok": self.ok, "better": self.better, "note": self.note}

    def line(self) -> str:
        ref = "" if self.reference is None else f"  reference {self.reference:10.4f} {self.unit}"
        ratio = "" if self.ratio is None else f"  ratio {self.ratio:7.3f}"
        sign = "≤" if self.better == "lower" else "≥"
        target = "" if self.target is None else f"  target {sign} {self.target:g} {self.unit}"
        verdict = "" if self.ok is None else ("  ok" if self.ok else "  MISSED")
        note = f"  ({self.note})" if self.note else ""
        return f"{self.name:<40} {self.value:10.4f} {self.unit:<4}{ref}{ratio}{target}{verdict}{note}"


def median_time(fn: Callable[[], object], repeat: int = 3, warmup: int = 1) -> float:
    """Median wall time of `fn()` in seconds after `warmup` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        gc.collect()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def modules() -> list[str]:
    """Names of the benchmark modules (`bench_*`), without the prefix."""
    import benchmarks

    return sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules(benchmarks.__path__)
                  if m.name.startswith("bench_"))


def wanted(name: str, select: list[str]) -> bool:
    """Whether figure `name` is selected (an empty selection selects everything)."""
    return not select or any(name.startswith(prefix) for prefix in select)


def run(names: Iterable[str]) -> Iterator[Figure]:
    """Figures of the selected benchmarks: a module name selects the whole module, any other
    name selects the figures whose names start with it."""
    names = list(names)
    available = modules()
    prefixes = [n for n in names if n not in available]
    for module in available:
        if names and module not in names and not prefixes:
            continue
        select = [] if not names or module in names else prefixes
        mod = importlib.import_module(f"benchmarks.bench_{module}")
        for figure in mod.run(select):
            if wanted(figure.name, select):
                yield figure
