"""The high single cells at the edges of the mine-scale extraction-level stress map
(``extraction_level_stress.png``) are not a side-wall effect of the CA stress model:
in a static, uniform column that is never drawn, under the default boundary
(``RenormaliseAtWalls``) and the mine-scale parameters (E 0.9947, s ~ N(4, 3)), the
cells next to the walls carry on average less than those further in, and their
highest values (p99 over 4 keys) are no higher: the high cells are the scatter of
the random exponent s, everywhere in rock the draw did not reach."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxcave import stress


def test_wall_cells_are_not_loaded_more():
    nx, ny, nz = 24, 24, 60
    grid = stress.StressGrid(jnp.full((nx, ny, nz), 2700.0), 2.0)
    params = stress.CAStressParams(0.9947, 4.0, 3.0)
    ring = np.zeros((nx, ny), bool)
    ring[:2] = ring[-2:] = True
    ring[:, :2] = ring[:, -2:] = True
    edge, inner = [], []
    for seed in range(4):
        r = stress.ca_stress(grid, params, key=jax.random.key(seed), save_field=False)
        f = np.asarray(r.base_stress_Pa) / 1e6
        edge.append(f[ring])
        inner.append(f[~ring])
    edge, inner = np.concatenate(edge), np.concatenate(inner)
    # seen: ring means 2.52-2.57 MPa against 2.78-2.80 MPa further in (each key)
    assert edge.mean() < inner.mean()
    # the tail: p99 4.5-4.9 MPa at the walls, 4.6-5.5 MPa further in (each key);
    # 10 % margin for the pooled p99's sampling error (about 180 ring cells a key)
    assert np.percentile(edge, 99) <= 1.1 * np.percentile(inner, 99)
