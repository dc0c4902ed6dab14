"""The wheel the robot installs holds every package: pyproject lists them by hand."""

from __future__ import annotations

import tomllib

from tests.conftest import ROOT


def test_every_package_of_the_source_tree_is_in_pyproject() -> None:
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    roots = {"pipebotd": ROOT / "pipebotd", "drivers": ROOT / "drivers"}
    roots.update({name: ROOT / path for name, path in cfg.get("package-dir", {}).items()})
    found = set()
    for name, root in roots.items():
        for init in root.rglob("__init__.py"):
            rel = init.parent.relative_to(root)
            found.add(".".join((name, *rel.parts)))
    missing = found - listed
    assert not missing, f"packages a wheel would leave out: {sorted(missing)}"
    data = cfg.get("package-data", {})
    for package in listed - found:  # data-only packages: their files must be declared
        assert package in data, f"{package} is listed but holds neither code nor declared data"
