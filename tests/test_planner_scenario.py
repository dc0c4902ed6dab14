"""Scenario-level validation of the site model: bad sites are refused with a clear message."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from pipebotd.config import load_scenario
from pipebotd.config.loader import ConfigError
from pipebotd.config.scenario import Scenario

SCENARIOS = Path(__file__).resolve().parent.parent / "config" / "scenarios"


def paper_data() -> dict[str, Any]:
    return load_scenario(SCENARIOS / "paper-two-arrays.toml").model_dump()


def refused(data: dict[str, Any]) -> str:
    with pytest.raises(ValidationError) as err:
        Scenario.model_validate(data)
    return str(err.value)


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_scenarios_load(path: Path) -> None:
    assert load_scenario(path).arrays


def test_overlapping_arrays_are_refused() -> None:
    d = paper_data()
    d["arrays"][1]["origin_e"] = [4.0, 4.2, 1.5]  # on top of array-1
    d["inspection_points"][1]["position_e"] = [4.5, 4.2, 1.5]
    assert "overlap" in refused(d) and "array-1" in refused(d)


def test_crossing_arrays_at_the_same_height_are_refused() -> None:
    d = paper_data()
    d["arrays"][1].update(origin_e=[4.0, 3.0, 1.5], yaw_deg=90.0)
    d["inspection_points"][1]["position_e"] = [4.0, 4.5, 1.5]
    assert "overlap" in refused(d)


def test_arrays_stacked_apart_in_height_and_touching_end_to_end_are_accepted() -> None:
    d = paper_data()
    d["arrays"][1].update(origin_e=[3.0, 4.0, 3.5])  # above array-1, clear of its pipes
    d["inspection_points"][1]["position_e"] = [3.5, 4.0, 3.5]
    Scenario.model_validate(d)
    d = paper_data()
    d["arrays"][1].update(origin_e=[5.0, 4.0, 1.5])  # continues array-1
    d["inspection_points"][1]["position_e"] = [5.5, 4.0, 1.5]
    d["connection"] = [[1, 1], [1, 1]]
    Scenario.model_validate(d)


def test_array_outside_the_workspace_is_refused() -> None:
    d = paper_data()
    d["arrays"][1]["origin_e"] = [9.0, 8.0, 1.5]  # its 2 m run ends beyond x = 10
    d["inspection_points"][1]["position_e"] = [9.5, 8.0, 1.5]
    assert "array-2" in refused(d) and "workspace" in refused(d)


def test_inspection_point_off_its_array_is_refused() -> None:
    d = paper_data()
    d["inspection_points"][0]["position_e"] = [5.5, 4.0, 1.5]  # beyond the end
    assert "IP-1" in refused(d) and "outside its pipes" in refused(d)
    d = paper_data()
    d["inspection_points"][0]["position_e"] = [4.5, 5.0, 1.5]  # beside the array
    assert "off the centre-line" in refused(d)
    d = paper_data()
    d["inspection_points"][0]["position_e"] = [4.5, 4.0, 2.5]  # in the air
    assert "top of array" in refused(d)


def test_home_in_a_no_fly_zone_is_refused() -> None:
    d = paper_data()
    d["no_fly"] = [{"name": "pad", "min_e": [1.0, 1.0, -1.0], "max_e": [3.0, 3.0, 1.0]}]
    assert "pad" in refused(d)


def test_existing_rules_still_hold() -> None:
    d = paper_data()
    d["connection"] = [[1, 1], [0, 1]]
    assert "symmetric" in refused(d)
    d = paper_data()
    d["inspection_points"][0]["position_e"] = [4.5, 14.0, 1.5]
    assert "outside the workspace" in refused(d)


def test_loader_reports_the_file(tmp_path: Path) -> None:
    text = (SCENARIOS / "paper-two-arrays.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("origin_e = [3.0, 8.0, 1.5]", "origin_e = [3.5, 4.1, 1.5]"))
    with pytest.raises(ConfigError, match="overlap"):
        load_scenario(bad)
