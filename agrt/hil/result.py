"""Scenario results: measured numbers, the checks against thresholds, and the threshold names.

Every check compares one measured metric with one threshold (``<=`` or ``>=``); a scenario
passes when all its checks pass. Thresholds have defaults derived from the driver's info and
the rig (see ``THRESHOLDS``) and can be overridden with ``agrt hil --threshold NAME=VALUE``.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, field
from typing import Any

from agrt.errors import ConfigError

SCENARIO_NAMES = ("small_moves", "latency", "stale_stream", "estop", "runtime_killed", "restart")  # run order

# name -> what it bounds and its default (docs/hil.md explains each).
THRESHOLDS: dict[str, str] = {
    "small_moves.err_max_rad": "max |q_meas - q_cmd| over the moves (default 0.02 rad)",
    "small_moves.err_rms_rad": "RMS of q_meas - q_cmd over the moves (default 0.01 rad)",
    "small_moves.final_err_rad": "max |q_meas - q_start| after the return (default 0.005 rad)",
    "small_moves.clamps": "clamps the driver reported during the moves (default 0)",
    "latency.apply_p50_s": "median setpoint send -> applying tick (default 2 periods + 2 ms)",
    "latency.apply_p99_s": "p99 setpoint send -> applying tick (default the setpoint deadline)",
    "latency.unapplied_frac": "fraction of setpoints never applied (default 0.02)",
    "stale_stream.detect_s": "last setpoint -> mode stopping (default min(deadline, timeout) + 1 period + tol)",
    "stale_stream.rest_s": "last setpoint -> at rest (default detect_s + stop-ramp bound + tol)",
    "estop.reaction_s": "e-stop put -> mode estop, driver clock (default 2 periods + tol)",
    "estop.rest_s": "e-stop put -> at rest (default reaction_s + stop-ramp bound + tol)",
    "runtime_killed.detect_s": "SIGKILL of the streaming child -> mode stopping (default as stale_stream)",
    "runtime_killed.rest_s": "SIGKILL of the streaming child -> at rest (default as stale_stream)",
    "restart.token_loss_s": "SIGKILL of the driver -> liveliness token gone (default 1.0 s, the link lease)",
    "restart.restart_s": "driver process start -> first state (default 20 s)",
    "restart.err_max_rad": "max tracking error of the move after the restart (default 0.02 rad)",
}

_OPS = {"<=": operator.le, ">=": operator.ge}


def parse_overrides(items: list[str] | None) -> dict[str, float]:
    """``["estop.reaction_s=0.004", ...]`` -> dict; ConfigError naming the bad item."""
    out: dict[str, float] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or name not in THRESHOLDS:
            raise ConfigError(f"--threshold {item!r}: expected NAME=VALUE with NAME one of {sorted(THRESHOLDS)}")
        try:
            v = float(value)
        except ValueError:
            raise ConfigError(f"--threshold {item!r}: value {value!r} is not a number") from None
        if not math.isfinite(v):
            raise ConfigError(f"--threshold {item!r}: value must be finite")
        out[name] = v
    return out


@dataclass
class Check:
    metric: str
    value: float
    op: str
    limit: float
    ok: bool
    kind: str = "limit"  # limit: value op limit; expect: a yes/no expectation (value 1 = met)

    def text(self) -> str:
        if self.kind == "expect":
            return self.metric + ("" if self.ok else " NOT MET")
        return f"{self.metric} {self.value:.4g} {self.op} {self.limit:.4g}"


@dataclass
class ScenarioResult:
    """What one scenario measured and concluded. ``status``: pass | fail | error | skip."""

    name: str
    status: str = "pass"
    metrics: dict[str, Any] = field(default_factory=dict)
    checks: list[Check] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    t_start_ns: int = 0
    t_end_ns: int = 0

    def measure(self, **metrics: Any) -> None:
        self.metrics.update(metrics)

    def check(self, metric: str, value: float, op: str, limit: float) -> bool:
        """Record ``value op limit``; a NaN value fails (nothing measured is not a pass)."""
        ok = bool(math.isfinite(value) and _OPS[op](value, limit))
        self.checks.append(Check(metric, float(value), op, float(limit), ok))
        self.metrics.setdefault(metric, float(value))
        if not ok and self.status == "pass":
            self.status = "fail"
        return ok

    def require(self, what: str, ok: bool, why: str) -> bool:
        """A yes/no expectation (e.g. 'no setpoint applied after the e-stop')."""
        self.checks.append(Check(what, float(ok), ">=", 1.0, bool(ok), "expect"))
        if not ok:
            self.notes.append(why)
            if self.status == "pass":
                self.status = "fail"
        return ok

    @property
    def passed(self) -> bool:
        return self.status in ("pass", "skip")

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "status": self.status, "duration_s": (self.t_end_ns - self.t_start_ns) / 1e9,
                "metrics": self.metrics, "notes": self.notes,
                "checks": [{"metric": c.metric, "kind": c.kind, "value": c.value, "op": c.op, "threshold": c.limit,
                            "ok": c.ok} for c in self.checks]}
