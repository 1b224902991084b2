"""Tree files: a tree's buffers as Parquet.

Rows ``(buffer, chunk, data)``: ``buffer`` is ``"interior"`` or ``"leaves"``,
``data`` holds up to 64 MiB of the buffer's bytes (little-endian, exactly as
uploaded to a device), ``chunk`` orders them.  Schema metadata (JSON values):
``voxtrace.format`` = ``"tree"``, ``voxtrace.format_version`` = 3 (1 held the
octree's leaves in grid positions; 2 had no ``buffer_bytes``),
``structure``, ``node_layout`` (name and size in bytes), ``buffer_bytes``
(each buffer's size, by which the loader allocates it), ``root``,
``root_cell``, ``dims``, ``grid_to_world``, ``stats`` (less
``build_seconds``: the same voxels give the same bytes) and ``digest``, a
BLAKE2b digest of the buffers and of the fields the traversal reads
(:func:`_digest`), so that a changed byte is found on load.  A loaded tree
is walked from its root first (:func:`accel.files.tree_check.check_tree`:
where the walk finds the fault, it names the node), then its digest is
checked.
"""

import numpy as np
import pyarrow as pa

from accel.files import checks
from accel.util.atomic import display
from accel.util.errors import InputError
from accel.builders.layouts import LAYOUTS
from accel.files.parquet import RowGroups, write_table
from accel.builders.trees import Tree, check_structure
from accel.files.tree_check import check_tree

FORMAT = "tree"
VERSION = 3
_CHUNK = 64 << 20


def _chunk_count(nbytes):
    """How many chunks :func:`_chunks` cuts ``nbytes`` bytes into (one, if empty)."""
    return max(1, -(-nbytes // _CHUNK))


def _chunks(data):
    """``data``'s bytes as a large-binary array of chunks of up to 64 MiB, without a copy."""
    raw = np.ascontiguousarray(data).view(np.uint8).reshape(-1)
    n = _chunk_count(raw.size)
    offsets = np.minimum(np.arange(n + 1, dtype=np.int64) * _CHUNK, raw.size)
    return pa.LargeBinaryArray.from_buffers(pa.large_binary(), n, [None, pa.py_buffer(offsets), pa.py_buffer(raw)])


def _digest(structure, root, root_cell, dims, grid_to_world, nodes, leaves):
    """Digest (:func:`accel.files.checks.digest`) of what a traversal of the tree reads: its fields and both
    buffers."""
    return checks.digest([structure, int(root), [int(v) for v in root_cell], [int(v) for v in dims],
                          np.asarray(grid_to_world, dtype=np.float64).tolist()], nodes, leaves)


def save_tree(tree, path):
    """Write a :class:`~accel.builders.trees.Tree` to ``path`` atomically.

    The chunks are views of the tree's buffers, and each is a row group of
    its own, so that writing holds about one chunk beside the tree.
    """
    parts = {"interior": _chunks(tree.nodes), "leaves": _chunks(tree.leaves)}
    table = pa.table({
        "buffer": pa.array([name for name, part in parts.items() for _ in range(len(part))], pa.string()),
        "chunk": pa.array([i for part in parts.values() for i in range(len(part))], pa.int32()),
        "data": pa.chunked_array(list(parts.values()), pa.large_binary()),
    })
    meta = {
        "structure": tree.structure,
        "node_layout": {"name": tree.layout.name, "size": tree.layout.size},
        "buffer_bytes": {name: int(np.asarray(buf).nbytes) for name, buf in (("interior", tree.nodes),
                                                                            ("leaves", tree.leaves))},
        "root": int(tree.root),
        "root_cell": [int(v) for v in tree.root_cell],
        "dims": [int(v) for v in tree.dims],
        "grid_to_world": tree.grid_to_world.tolist(),
        # Without the build time, so that the same voxels give the same bytes.
        "stats": {k: v for k, v in tree.stats.items() if k != "build_seconds"},
        "digest": _digest(tree.structure, tree.root, tree.root_cell, tree.dims, tree.grid_to_world, tree.nodes,
                          tree.leaves),
    }
    # No dictionary or statistics for the chunks: each would hash or copy 64 MiB values.
    write_table(table, path, FORMAT, VERSION, meta, row_group_size=1, use_dictionary=["buffer"],
                write_statistics=["buffer", "chunk"])


def _no_nulls(shown, table, columns):
    for name in columns:
        if table.column(name).null_count:
            raise InputError(f"{shown}: column {name!r} holds nulls")


def _read_buffer(groups, chunks, size, group_rows):
    """The ``size`` bytes of one buffer: its ``chunks`` ((chunk, row group, row) in chunk order) one after
    the other; a group holding several chunks is read once for all of them.

    ``size`` comes from the file's metadata rather than from the footer's column sizes: pyarrow aborts the
    process (a C++ exception it does not catch) on some damaged column statistics in the footer.
    ``group_rows`` holds each group's row count as its index columns read; the data column must agree.
    """
    out = np.empty(size, dtype=np.uint8)
    at, held, table = 0, None, None
    for _, g, r in chunks:
        if g != held:
            table = groups.read(g, ["data"])
            _no_nulls(groups.shown, table, ("data",))
            if table.num_rows != group_rows[g]:
                raise InputError(f"{groups.shown}: row group {g} holds {table.num_rows} data values and "
                                 f"{group_rows[g]} index rows; a damaged file")
            held = g
        piece = np.frombuffer(table.column("data")[r].as_buffer(), dtype=np.uint8)
        if at + piece.size > out.size:
            raise InputError(f"{groups.shown}: chunk data larger than metadata voxtrace.buffer_bytes says; "
                             "a damaged file")
        out[at:at + piece.size] = piece
        at += piece.size
    if at != size:
        raise InputError(f"{groups.shown}: chunk data of {at} bytes where metadata voxtrace.buffer_bytes says "
                         f"{size}; a damaged file")
    return out


def load_tree(path):
    """Read a tree file written by :func:`save_tree`.

    The file is read one row group (one chunk, as :func:`save_tree` writes
    them) at a time into the tree's own buffers, sized by its metadata
    ``buffer_bytes``, so loading holds about one chunk beside the tree.

    Raises
    ------
    InputError
        If the file is not a version-3 tree file, its node layout differs
        from this voxtrace's, or it is damaged (a one-line message naming
        the file, and the node where the walk finds the fault).
    """
    with RowGroups(path, FORMAT, VERSION) as groups:
        meta, shown = groups.meta, groups.shown
        structure = checks.require(path, meta, "structure")
        try:
            structure = check_structure(structure)
        except InputError as err:
            raise InputError(f"{shown}: metadata voxtrace.structure: {err}") from None
        layout = LAYOUTS[structure]
        if meta.get("node_layout") != {"name": layout.name, "size": layout.size}:
            raise InputError(f"{shown}: node layout {meta.get('node_layout')} differs from this voxtrace's "
                             f"{layout.name} ({layout.size} bytes); rebuild the tree")
        expected = {"buffer": pa.string(), "chunk": pa.int32(), "data": pa.large_binary()}
        for name, kind in expected.items():
            if name not in groups.schema.names or groups.schema.field(name).type != kind:
                raise InputError(f"{shown}: column {name!r} must exist and be {kind}")
        dims = checks.int_vector(path, meta, "dims", 1, checks.MAX_DIM)
        root_cell = checks.int_vector(path, meta, "root_cell", 0, checks.MAX_DIM, n=6)
        grid_to_world = checks.transform(path, meta)
        stats = checks.require(path, meta, "stats")
        if not isinstance(stats, dict):
            raise InputError(f"{shown}: metadata voxtrace.stats must be a JSON object")
        sizes = checks.require(path, meta, "buffer_bytes")
        item = {"interior": layout.dtype.itemsize, "leaves": 2}
        if not isinstance(sizes, dict) or sorted(sizes) != ["interior", "leaves"] or not all(
                type(v) is int and v >= 0 and v % item[k] == 0 for k, v in sizes.items()):
            raise InputError(f"{shown}: metadata voxtrace.buffer_bytes must map 'interior' and 'leaves' to "
                             f"byte counts of whole {layout.name} nodes ({item['interior']} bytes) and uint16 "
                             "leaves")
        rows, group_rows = [], []  # rows: (buffer, chunk, row group, row within it)
        for g in range(groups.num_row_groups):
            index = groups.read(g, ["buffer", "chunk"])
            _no_nulls(shown, index, ("buffer", "chunk"))
            group_rows.append(index.num_rows)
            rows += [(n, c, g, r) for r, (n, c) in enumerate(zip(index.column("buffer").to_pylist(),
                                                                    index.column("chunk").to_pylist()))]
        unknown = {n for n, *_ in rows} - {"interior", "leaves"}
        if unknown:
            raise InputError(f"{shown}: column 'buffer' holds {sorted(unknown)}; expected only 'interior' and "
                             "'leaves'")
        buffers = {}
        for name in ("interior", "leaves"):
            mine = sorted((c, g, r) for n, c, g, r in rows if n == name)
            # As save_tree cuts them: then the size allocated is that of the chunks the file holds.
            expected = _chunk_count(sizes[name])
            if [c for c, _, _ in mine] != list(range(expected)):
                raise InputError(f"{shown}: buffer {name!r} has chunks {[c for c, _, _ in mine][:8]}; expected "
                                 f"0 to {expected - 1}, as its {sizes[name]} bytes (metadata voxtrace.buffer_bytes) "
                                 "make")
            buffers[name] = _read_buffer(groups, mine, sizes[name], group_rows)
    # A reference: an interior node or a leaf (check_tree says whether it is one of this file's).
    root = checks.integer(path, meta, "root", 0, (1 << 32) - 1)
    # The walk first: where it finds the fault, its message names the node.
    tree = check_tree(Tree(
        structure=structure,
        # Views of the bytes, not .astype or .copy: numpy copies structured arrays field by
        # field, leaving the padding bytes undefined.
        nodes=buffers["interior"].view(layout.dtype),
        leaves=buffers["leaves"].view("<u2"),
        root=root,
        root_cell=root_cell,
        dims=dims,
        grid_to_world=grid_to_world,
        stats=stats,
    ), shown)
    if checks.require(path, meta, "digest") != _digest(structure, root, root_cell, dims, grid_to_world,
                                                       tree.nodes, tree.leaves):
        raise InputError(f"{shown}: its buffers or fields differ from those it was written with (metadata "
                         "voxtrace.digest): the file is damaged; build the tree again")
    return tree
