"""Calibrated parameter sets, derived by the calibration experiments and shipped as
JSON with their provenance (``jaxcave/scenarios/calibrated/*.json``).

- ``flow.json``: n, m, threshold and order fitted to the Paper 3 isolated draw by
  ``experiments/flow_calibration.py --write-calibration``;
- ``stress.json``: R and the E_min(h) knots fitted on test 0 with that flow by
  ``experiments/stress_draw_strategies.py --write-calibration``.

Each file holds ``values`` (the constants, with standard errors where the fit gives
them) and ``provenance`` (command, commit, date, machine, seed, replicates, order,
threshold). Nothing here is typed by hand: rerun the experiment to change them.
"""

from __future__ import annotations

import json
import pathlib

__all__ = ["load_calibration", "write_calibration", "calibration_path"]

_DIR = pathlib.Path(__file__).resolve().parent / "calibrated"
_NAMES = ("flow", "stress")


def calibration_path(name: str) -> pathlib.Path:
    """Path of the shipped calibration ``name`` (``"flow"`` or ``"stress"``)."""
    if name not in _NAMES:
        raise ValueError(f"calibration name={name!r}: expected one of {_NAMES}")
    return _DIR / f"{name}.json"


def load_calibration(name: str) -> dict:
    """``{"values": {...}, "provenance": {...}}`` of the shipped calibration."""
    path = calibration_path(name)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise RuntimeError(f"{path}: cannot read the shipped calibration ({e})") from e
    if not isinstance(data.get("values"), dict) or "provenance" not in data:
        raise RuntimeError(f"{path}: expected 'values' and 'provenance'")
    return data


def write_calibration(name: str, values: dict, provenance: dict) -> pathlib.Path:
    """Write the calibration ``name`` into the package (a calibration experiment's
    ``--write-calibration``); returns the path."""
    path = calibration_path(name)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(
        json.dumps(dict(values=values, provenance=provenance), indent=1) + "\n"
    )
    return path
