"""jaxcave: differentiable gravity flow, stress and fragmentation for block caving.

Subpackages, one concept each (imported on first use, so ``import jaxcave`` stays
cheap):

- :mod:`jaxcave.data`: bundled thesis datasets and validated loaders.
- :mod:`jaxcave.stress`: Janssen closed forms and the cellular-automaton stress model.
- :mod:`jaxcave.calibration`: constraint transforms and gradient-based fitting.
- :mod:`jaxcave.comminution`: particle size distributions, the BCCM and travel breakage.
- :mod:`jaxcave.flow`: the void-diffusion gravity-flow cellular automaton.
- :mod:`jaxcave.coupled`: flow, stress and fragmentation acting on each other.
- :mod:`jaxcave.planning`: draw control and the thesis's planning formulas.
- :mod:`jaxcave.scenarios`: builders for the thesis's scenarios.
- :mod:`jaxcave.io`: readers and writers for mine-planning formats.
- :mod:`jaxcave.runner`: scenario files, runs and reports (the ``jaxcave`` CLI).
- :mod:`jaxcave.parallel`: ensembles sharded across devices and hosts.
"""

import importlib

__version__ = "0.1.0"

_SUBPACKAGES = (
    "calibration",
    "comminution",
    "coupled",
    "data",
    "flow",
    "io",
    "parallel",
    "planning",
    "runner",
    "scenarios",
    "stress",
)


# the switch of the checks inside jit (docs/reliability.md), also imported lazily
_VALIDATION = ("set_jit_checks", "jit_checks", "jit_checks_enabled")


def __getattr__(name):
    if name in _SUBPACKAGES:
        return importlib.import_module(f".{name}", __name__)
    if name in _VALIDATION:
        return getattr(importlib.import_module("._validate", __name__), name)
    raise AttributeError(f"module 'jaxcave' has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_SUBPACKAGES, *_VALIDATION])
