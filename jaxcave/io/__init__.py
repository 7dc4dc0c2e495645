"""Readers for the input files mine planners already have (NumPy, host side).

Block model, drawpoints, draw schedule (long form or MassFlow's wide form) and cave
surface CSVs become frozen records of NumPy arrays, and a cave shape also comes from
the faces of a DXF (:func:`read_cave_dxf`, ezdxf); every malformed input raises
:class:`InputError` naming the file (and line, column and value where they apply).
Formats: ``docs/formats.md``. Writers for run outputs: :func:`write_csv` (floats to
15 significant digits), :func:`write_vti` / :func:`read_vti` (VTK ImageData for
ParaView) and
:func:`write_netcdf` / :func:`read_netcdf` (netCDF for xarray; ``docs/cli.md``).
"""

from ._block_model import (
    GRID_TOL as GRID_TOL,
    BlockModelTable as BlockModelTable,
    read_block_model_csv as read_block_model_csv,
)
from ._cave_dxf import read_cave_dxf as read_cave_dxf
from ._cave_periods import (
    read_cave_shapes as read_cave_shapes,
    read_cave_surface_periods_csv as read_cave_surface_periods_csv,
)
from ._cave_surface import read_cave_surface_csv as read_cave_surface_csv
from ._drawpoints import (
    DrawpointRecord as DrawpointRecord,
    read_drawpoints_csv as read_drawpoints_csv,
)
from ._history import (
    HistoryTable as HistoryTable,
    read_history_csv as read_history_csv,
)
from ._markers import (
    MarkerTable as MarkerTable,
    RecoveryTable as RecoveryTable,
    read_markers_csv as read_markers_csv,
    read_recoveries_csv as read_recoveries_csv,
)
from ._netcdf import read_netcdf as read_netcdf, write_netcdf as write_netcdf
from ._schedule import (
    DrawScheduleTable as DrawScheduleTable,
    read_schedule_csv as read_schedule_csv,
    write_schedule_csv as write_schedule_csv,
)
from ._table import InputError as InputError
from ._writers import (
    read_vti as read_vti,
    write_csv as write_csv,
    write_vti as write_vti,
)

__all__ = [
    "GRID_TOL",
    "BlockModelTable",
    "read_block_model_csv",
    "read_cave_dxf",
    "read_cave_surface_csv",
    "read_cave_shapes",
    "read_cave_surface_periods_csv",
    "DrawpointRecord",
    "read_drawpoints_csv",
    "DrawScheduleTable",
    "read_schedule_csv",
    "write_schedule_csv",
    "InputError",
    "HistoryTable",
    "read_history_csv",
    "MarkerTable",
    "RecoveryTable",
    "read_markers_csv",
    "read_recoveries_csv",
    "read_vti",
    "read_netcdf",
    "write_netcdf",
    "write_csv",
    "write_vti",
]
