"""Per-stage latency accounting: every stage records, overruns are counted, nothing is silent."""

from __future__ import annotations

from collections import defaultdict

import numpy as np


class LatencyRecorder:
    """Collects durations (ms) per stage; optional budgets count overruns."""

    def __init__(self, budgets_ms: dict[str, float] | None = None):
        self._samples: dict[str, list[float]] = defaultdict(list)
        self.budgets_ms = dict(budgets_ms or {})
        self.overruns: dict[str, int] = defaultdict(int)

    def add(self, stage: str, ms: float) -> None:
        self._samples[stage].append(float(ms))
        b = self.budgets_ms.get(stage)
        if b is not None and ms > b:
            self.overruns[stage] += 1

    def count(self, stage: str) -> int:
        return len(self._samples.get(stage, ()))

    def medians(self) -> dict[str, float]:
        return {k: float(np.median(v)) for k, v in self._samples.items() if v}

    def summary(self) -> dict[str, dict[str, float]]:
        out = {}
        for k, v in self._samples.items():
            a = np.asarray(v)
            out[k] = {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)),
                      "p90_ms": float(np.percentile(a, 90)), "p99_ms": float(np.percentile(a, 99)),
                      "max_ms": float(a.max()), "overruns": int(self.overruns.get(k, 0))}
        return out

    def table(self) -> str:
        rows = [f"{'stage':<22}{'n':>6}{'p50 ms':>10}{'p90 ms':>10}{'p99 ms':>10}{'max ms':>10}{'over':>6}"]
        for k, s in self.summary().items():
            rows.append(f"{k:<22}{s['n']:>6}{s['p50_ms']:>10.2f}{s['p90_ms']:>10.2f}"
                        f"{s['p99_ms']:>10.2f}{s['max_ms']:>10.2f}{s['overruns']:>6}")
        return "\n".join(rows)
