"""Tree files: a tree's buffers as Parquet.

Rows ``(buffer, chunk, data)``: ``buffer`` is ``"interior"`` or ``"leaves"``,
``data`` holds up to 64 MiB of the buffer's bytes (little-endian, exactly as
uploaded to a device), ``chunk`` orders them.  Schema metadata (JSON values):
``voxtrace.format`` = ``"tree"``, ``voxtrace.format_version`` = 1,
``structure``, ``node_layout`` (name and size in bytes), ``root``,
``root_cell``, ``dims``, ``grid_to_world`` and ``stats`` (less
``build_seconds``: the same voxels give the same bytes).
"""

import numpy as np
import pyarrow as pa

from accel.util.errors import InputError
from accel.builders.layouts import LAYOUTS
from accel.files.parquet import read_table, write_table
from accel.builders.trees import Tree, check_structure

FORMAT = "tree"
VERSION = 1
_CHUNK = 64 << 20


def _chunks(name, data):
    raw = data.tobytes()
    n = max(1, -(-len(raw) // _CHUNK))
    return [(name, i, raw[i * _CHUNK:(i + 1) * _CHUNK]) for i in range(n)]


def save_tree(tree, path):
    """Write a :class:`~accel.builders.trees.Tree` to ``path`` atomically."""
    rows = _chunks("interior", tree.nodes) + _chunks("leaves", tree.leaves)
    table = pa.table({
        "buffer": pa.array([r[0] for r in rows], pa.string()),
        "chunk": pa.array([r[1] for r in rows], pa.int32()),
        "data": pa.array([r[2] for r in rows], pa.large_binary()),
    })
    meta = {
        "structure": tree.structure,
        "node_layout": {"name": tree.layout.name, "size": tree.layout.size},
        "root": int(tree.root),
        "root_cell": [int(v) for v in tree.root_cell],
        "dims": [int(v) for v in tree.dims],
        "grid_to_world": tree.grid_to_world.tolist(),
        # Without the build time, so that the same voxels give the same bytes.
        "stats": {k: v for k, v in tree.stats.items() if k != "build_seconds"},
    }
    write_table(table, path, FORMAT, VERSION, meta)


def load_tree(path):
    """Read a tree file written by :func:`save_tree`.

    Raises
    ------
    InputError
        If the file is not a version-1 tree file or its node layout differs
        from this voxtrace's.
    """
    table, meta = read_table(path, FORMAT, VERSION)
    structure = check_structure(meta.get("structure"))
    layout = LAYOUTS[structure]
    if meta.get("node_layout") != {"name": layout.name, "size": layout.size}:
        raise InputError(f"{path}: node layout {meta.get('node_layout')} differs from this voxtrace's "
                         f"{layout.name} ({layout.size} bytes); rebuild the tree")
    rows = sorted(zip(table.column("buffer").to_pylist(), table.column("chunk").to_pylist(),
                      range(table.num_rows)))
    data = table.column("data")
    buffers = {name: b"".join(data[i].as_py() for n, _, i in rows if n == name) for name in ("interior", "leaves")}
    return Tree(
        structure=structure,
        # bytearray, not .copy(): numpy copies structured arrays field by field,
        # leaving the padding bytes undefined.
        nodes=np.frombuffer(bytearray(buffers["interior"]), dtype=layout.dtype),
        leaves=np.frombuffer(bytearray(buffers["leaves"]), dtype="<u2"),
        root=int(meta["root"]),
        root_cell=np.asarray(meta["root_cell"], dtype=np.int64),
        dims=np.asarray(meta["dims"], dtype=np.int64),
        grid_to_world=np.asarray(meta["grid_to_world"], dtype=np.float64),
        stats=meta["stats"],
    )
