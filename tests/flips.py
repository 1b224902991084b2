"""A file with one bit flipped: the damage the load checks of voxel and tree files are tested against."""


def flipped(path, at, bit, out):
    """Write ``path``'s bytes to ``out`` with bit ``bit`` of byte ``at`` (modulo the size) flipped; return ``out``."""
    data = bytearray(path.read_bytes())
    data[at % len(data)] ^= 1 << bit
    out.write_bytes(bytes(data))
    return out
