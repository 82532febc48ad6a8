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


STAGES = ("perception", "policy", "planning")


class LatencyModel:
    """How long a compute stage takes in the episode's time (docs/runtime.md).

    ``wall``: the stage took what it took (hardware and the realtime rehearsal; nothing added).
    ``fixed``: simulated time moves by the configured value per stage, whatever the machine
    does: runs are bit-reproducible. ``measured``: by the CPU seconds the process spent in the
    stage, which load inflates far less than wall time.
    """

    KINDS = ("wall", "fixed", "measured")

    def __init__(self, kind: str, fixed_ms: dict[str, float] | None = None):
        if kind not in self.KINDS:
            from agrt.errors import ConfigError

            raise ConfigError(f"latency model {kind!r}; allowed: {list(self.KINDS)}")
        self.kind = kind
        self.fixed_ms = {s: float((fixed_ms or {}).get(s, 0.0)) for s in STAGES}

    @classmethod
    def from_rig(cls, sim_cfg, kind: str | None = None, overrides_ms: dict[str, float] | None = None):
        ms = {s: getattr(sim_cfg.latency, f"{s}_ms") for s in STAGES}
        ms.update(overrides_ms or {})
        return cls(kind or sim_cfg.latency_model, ms)

    def charge_ms(self, stage: str, wall_ms: float, cpu_ms: float) -> float:
        """The stage's latency in the episode's time, ms."""
        if self.kind == "fixed":
            return self.fixed_ms[stage]
        return cpu_ms if self.kind == "measured" else wall_ms

    def describe(self) -> dict:
        out = {"kind": self.kind}
        if self.kind == "fixed":
            out["stage_ms"] = dict(self.fixed_ms)
        return out

    def text(self) -> str:
        if self.kind == "fixed":
            return "fixed (" + ", ".join(f"{s} {v:g} ms" for s, v in self.fixed_ms.items()) + ")"
        return {"measured": "measured (process CPU time per stage)", "wall": "wall (wall-clock time)"}[self.kind]


def parse_latency_ms(text: str | None) -> dict[str, float]:
    """``"perception=30,policy=120"`` -> {stage: ms}; ConfigError naming a bad item."""
    from agrt.errors import ConfigError

    out: dict[str, float] = {}
    for item in filter(None, (x.strip() for x in (text or "").split(","))):
        name, _, value = item.partition("=")
        try:
            ms = float(value)
        except ValueError:
            ms = float("nan")
        if name not in STAGES or not np.isfinite(ms) or ms < 0:
            raise ConfigError(f"--latency-ms item {item!r}: expected <stage>=<ms >= 0> with stage in {list(STAGES)}")
        out[name] = ms
    return out
