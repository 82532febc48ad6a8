"""One clock: nothing outside ``agrt/timing`` reads or sleeps on ``time``/``asyncio`` directly.

Every ``.py`` file under ``agrt/``, ``drivers/`` and ``tools/`` (except ``agrt/timing/``) is parsed
with ``ast``; a use of a forbidden function fails the test with ``file:line``. Forbidden:
``time.time``, ``time_ns``, ``monotonic``, ``monotonic_ns``, ``sleep``, ``perf_counter``,
``perf_counter_ns``, ``process_time``, ``thread_time`` (also their ``_ns`` variants), and
``asyncio.sleep``, ``wait_for``, ``timeout``: called, or passed on as a value
(``default_factory=time.time``), through the module (``time.sleep``, ``import time as t``),
or imported by name (``from time import sleep``). ``time.strftime``/``localtime``/``gmtime``
are fine. Use :mod:`agrt.timing` instead (docs/runtime.md).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROOTS = ("agrt", "drivers", "tools")
EXEMPT = (Path("agrt") / "timing",)

FORBIDDEN = {
    "time": frozenset({"time", "time_ns", "monotonic", "monotonic_ns", "sleep", "perf_counter", "perf_counter_ns",
                       "process_time", "process_time_ns", "thread_time", "thread_time_ns"}),
    "asyncio": frozenset({"sleep", "wait_for", "timeout"}),
}
REPLACEMENT = "use agrt.timing (now_ns, monotonic_s/ns, sleep_s, asleep, await_timeout, perf_s, wall_*)"


def forbidden_uses(source: str, filename: str = "<string>") -> list[tuple[int, str]]:
    """(line, what) for every use of a forbidden clock function in ``source``."""
    tree = ast.parse(source, filename)
    modules: dict[str, str] = {}  # local name -> "time" | "asyncio"
    names: dict[str, str] = {}  # local name -> "time.sleep", ...
    hits: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in FORBIDDEN:
                    modules[a.asname or a.name] = a.name
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module in FORBIDDEN:
            for a in node.names:
                if a.name in FORBIDDEN[node.module]:
                    names[a.asname or a.name] = f"{node.module}.{a.name}"
                    hits.append((node.lineno, f"from {node.module} import {a.name}"))
                elif a.name == "*":
                    hits.append((node.lineno, f"from {node.module} import *"))
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load) and isinstance(node.value, ast.Name)
                and node.value.id in modules and node.attr in FORBIDDEN[modules[node.value.id]]):
            hits.append((node.lineno, f"{modules[node.value.id]}.{node.attr}"))
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Load) and node.id in names:
            hits.append((node.lineno, names[node.id]))
    return sorted(set(hits))


def _sources() -> list[Path]:
    out = []
    for root in ROOTS:
        for p in sorted((REPO / root).rglob("*.py")):
            rel = p.relative_to(REPO)
            if any(rel.is_relative_to(e) for e in EXEMPT) or ".venv" in rel.parts:
                continue
            out.append(p)
    return out


def test_no_direct_clock_calls_outside_agrt_timing():
    files = _sources()
    assert len(files) > 50  # the walk found the tree
    bad = []
    for p in files:
        for line, what in forbidden_uses(p.read_text(), str(p)):
            bad.append(f"{p.relative_to(REPO)}:{line}: {what}")
    assert not bad, f"direct clock use outside agrt/timing ({REPLACEMENT}):\n" + "\n".join(bad)


@pytest.mark.parametrize("src, line, what", [
    ("import time\nx = 1\ntime.sleep(0.1)\n", 3, "time.sleep"),
    ("import time\nt = time.time()\n", 2, "time.time"),
    ("import time\nt = time.time_ns()\n", 2, "time.time_ns"),
    ("import time\nt = time.monotonic()\n", 2, "time.monotonic"),
    ("import time\nt = time.monotonic_ns()\n", 2, "time.monotonic_ns"),
    ("import time\nt = time.perf_counter()\n", 2, "time.perf_counter"),
    ("import time\nt = time.perf_counter_ns()\n", 2, "time.perf_counter_ns"),
    ("import time\nt = time.process_time()\n", 2, "time.process_time"),
    ("import time\nt = time.thread_time()\n", 2, "time.thread_time"),
    ("import time as t\n\ndef f():\n    return t.monotonic()\n", 4, "time.monotonic"),
    ("from time import sleep\n", 1, "from time import sleep"),
    ("from time import monotonic as mono\nx = mono()\n", 2, "time.monotonic"),
    ("from time import perf_counter\nx = perf_counter()\n", 2, "time.perf_counter"),
    ("from dataclasses import field\nimport time\nf = field(default_factory=time.time)\n", 3, "time.time"),
    ("import asyncio\nasync def f():\n    await asyncio.sleep(1)\n", 3, "asyncio.sleep"),
    ("import asyncio\nasync def f(aw):\n    return await asyncio.wait_for(aw, 1)\n", 3, "asyncio.wait_for"),
    ("import asyncio\nasync def f():\n    async with asyncio.timeout(1):\n        pass\n", 3, "asyncio.timeout"),
    ("import asyncio as aio\nasync def f():\n    await aio.sleep(0)\n", 3, "asyncio.sleep"),
    ("from asyncio import sleep\n", 1, "from asyncio import sleep"),
    ("from asyncio import wait_for as wf\nasync def f(aw):\n    await wf(aw, 1)\n", 3, "asyncio.wait_for"),
    ("from asyncio import timeout\n", 1, "from asyncio import timeout"),
])
def test_checker_catches_each_forbidden_form(src, line, what):
    assert (line, what) in forbidden_uses(src)


@pytest.mark.parametrize("src", [
    "import time\ns = time.strftime('%Y', time.localtime())\n",
    "import time\ns = time.gmtime(0)\n",
    "from time import strftime\n",
    "import asyncio\nasync def f():\n    await asyncio.gather()\n    asyncio.run(f())\n",
    "from agrt import timing\ntiming.sleep_s(0.1)\nx = timing.monotonic_s()\n",
    "class C:\n    def sleep(self):\n        pass\nC().sleep()\ntime = C()\n",  # no import: not the module
    "def f(time):\n    return time\n",
    "import datetime\nx = datetime.time(1)\n",
])
def test_checker_allows_formatting_and_agrt_timing(src):
    assert forbidden_uses(src) == []
