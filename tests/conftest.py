"""Test configuration: float64 and strict dtype promotion for every test.

Following diffrax and equinox, the whole suite runs in float64 with
``jax_numpy_dtype_promotion="strict"`` so that accidental promotions (a Python
float64 constant meeting a float32 array, an int meeting a float) fail loudly.
"""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")


import pytest  # noqa: E402


def copy_quiet_demo(folder):
    """Copy the bundled scenario folder to ``folder / "sc"`` with figures and fields
    off (report-only runs); returns the path of its demo.toml."""
    import shutil

    from jaxcave import runner

    sc = folder / "sc"
    shutil.copytree(runner.bundled_scenario_path().parent, sc)
    toml = sc / "demo.toml"
    toml.write_text(
        toml.read_text()
        .replace("figures = true", "figures = false")
        .replace("fields = true", "fields = false")
    )
    return toml


@pytest.fixture
def quiet_demo(tmp_path):
    """The bundled scenario, report-only, in tmp_path (:func:`copy_quiet_demo`)."""
    return copy_quiet_demo(tmp_path)
