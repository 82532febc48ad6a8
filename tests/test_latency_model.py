"""The latency model that charges compute to simulated time, and the flags that choose it."""

from __future__ import annotations

import pytest

from agrt.config import load_rig
from agrt.errors import ConfigError
from agrt.runtime.deploy import deploy
from agrt.runtime.latency import LatencyModel, parse_latency_ms


def test_fixed_model_charges_the_configured_values_whatever_the_compute_took():
    m = LatencyModel("fixed", {"perception": 30, "policy": 120, "planning": 20})
    assert m.charge_ms("policy", wall_ms=900.0, cpu_ms=800.0) == 120.0
    assert m.describe() == {"kind": "fixed", "stage_ms": {"perception": 30.0, "policy": 120.0, "planning": 20.0}}
    assert "policy 120 ms" in m.text()


def test_measured_model_charges_cpu_time_and_wall_model_wall_time():
    assert LatencyModel("measured").charge_ms("planning", wall_ms=50.0, cpu_ms=12.5) == 12.5
    assert LatencyModel("wall").charge_ms("planning", wall_ms=50.0, cpu_ms=12.5) == 50.0
    with pytest.raises(ConfigError, match="latency model 'gpu'"):
        LatencyModel("gpu")


def test_rig_defaults_and_command_line_overrides():
    rig = load_rig(None, manipulator="ur5")
    m = LatencyModel.from_rig(rig.sim, None, parse_latency_ms("policy=45.5"))
    assert m.kind == rig.sim.latency_model == "fixed"
    assert m.fixed_ms == {"perception": 30.0, "policy": 45.5, "planning": 20.0}
    assert LatencyModel.from_rig(rig.sim, "measured").kind == "measured"


@pytest.mark.parametrize("text", ["policy", "policy=-1", "gpu=3", "policy=nan", "policy=fast"])
def test_bad_latency_items_name_the_item_and_the_allowed_stages(text):
    with pytest.raises(ConfigError, match=r"--latency-ms item .*stage in \['perception', 'policy', 'planning'\]"):
        parse_latency_ms(text)


def test_realtime_and_latency_flags_need_a_dry_run_on_simulated_time(tmp_path):
    with pytest.raises(ConfigError, match="--realtime applies to --dry-run only"):
        deploy("ur5", "book.pt", None, dry_run=False, run_dir=tmp_path, realtime=True)
    with pytest.raises(ConfigError, match="apply to simulated time only"):
        deploy("ur5", "book.pt", None, dry_run=True, run_dir=tmp_path, realtime=True, latency_model="measured")
