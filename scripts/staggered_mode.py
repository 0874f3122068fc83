#!/usr/bin/env python3
"""The staggered momentum modes in capsflow fluid snapshots (DIR/vtk/fluid_*.vti).

    python3 scripts/staggered_mode.py RUN/vtk/fluid_*.vti

Per snapshot, for each axis a of even length: A_a = |mean over the cells of (-1)^{x_a} u_a|,
the velocity along a that alternates in sign from one lattice plane to the next, uniform
across the box. The lattice Boltzmann step leaves this mode unchanged up to its sign whatever
the collision, so viscosity does not damp it, and the two-point kernel can feed it in dense
elastic suspensions (docs/results.md, "The end explained"). A run stops when a mode exceeds
`[stability] staggered_mode` (5 %) of the largest fluid speed. This script shows how it grew
before that, or in runs made before the check existed. The last column is A over the largest
speed of the snapshot.

Reads the raw appended binary that capsflow writes (UInt64 headers, Float64 density, Float32
velocity). Standard library only; about a second per 10^6 cells.
"""
import array
import math
import re
import struct
import sys


def read(path):
    b = open(path, 'rb').read()
    head_end = b.index(b'<AppendedData')
    head = b[:head_end].decode()
    start = b.index(b'_', head_end) + 1
    ext = [int(v) for v in re.search(r'WholeExtent="([\d ]+)"', head).group(1).split()]
    size = [ext[1] - ext[0] + 1, ext[3] - ext[2] + 1, ext[5] - ext[4] + 1]
    for m in re.finditer(r'<DataArray type="(\w+)" Name="velocity" NumberOfComponents="3" format="appended" offset="(\d+)"', head):
        t, off = m.group(1), int(m.group(2))
        p = start + off
        nbytes = struct.unpack_from('<Q', b, p)[0]
        v = array.array({'Float32': 'f', 'Float64': 'd'}[t])
        v.frombytes(b[p + 8:p + 8 + nbytes])
        if sys.byteorder != 'little':
            v.byteswap()
        return size, v
    raise SystemExit(f'{path}: no velocity array')


def analyse(path):
    (nx, ny, nz), v = read(path)
    n = nx * ny * nz
    sums = [0.0, 0.0, 0.0]
    top = 0.0
    i = 0
    for z in range(nz):
        for y in range(ny):
            for x in range(nx):
                ux, uy, uz = v[3 * i], v[3 * i + 1], v[3 * i + 2]
                sums[0] += ux if x % 2 == 0 else -ux
                sums[1] += uy if y % 2 == 0 else -uy
                sums[2] += uz if z % 2 == 0 else -uz
                top = max(top, ux * ux + uy * uy + uz * uz)
                i += 1
    amp = [abs(s) / n if length % 2 == 0 else float('nan')
           for s, length in zip(sums, (nx, ny, nz))]
    return amp, math.sqrt(top)


if len(sys.argv) < 2:
    sys.exit(__doc__)
for path in sys.argv[1:]:
    amp, top = analyse(path)
    step = int(re.search(r'(\d+)\.vti', path).group(1))
    worst = max((a for a in amp if a == a), default=0.0)
    ratio = worst / top if top > 0 else 0.0
    print(f"step {step:>9}: A_x {amp[0]:.3e}  A_y {amp[1]:.3e}  A_z {amp[2]:.3e}  "
          f"max |u| {top:.4e}  largest A / max |u| {ratio:.2e}", flush=True)
