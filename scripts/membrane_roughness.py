#!/usr/bin/env python3
"""Mesh-scale roughness of the membranes in capsflow snapshots (DIR/vtk/membranes_*.vtp).

    python3 scripts/membrane_roughness.py RUN/vtk/membranes_*.vtp

Per snapshot, over every face of every capsule:
  - the rms angle between the normals of faces that share an edge: on a smooth surface the
    distance between the two faces' centroids over the radius of curvature, h/(√3 R) for a
    sphere meshed with edge h (0.087 rad on the R = 5 icosphere of 1280 faces, 0.064 on the
    R = 8 one of 2420); a membrane corrugated at the scale of its faces has more;
  - r of the elastic and of the viscous tension: the rms of a face's tension (9 components,
    Frobenius) minus the mean of its three edge neighbours', over the rms tension. This is the
    face-mode ratio of src/membrane/face_mode.rs (smooth: 0.1-0.35; uncorrelated: 1.15),
    here for the elastic tension too. At t = 0 the tension is zero and r means nothing.
Reads the raw appended binary that capsflow writes (UInt64 headers, Float64/Int64 arrays).
Standard library only; a few seconds per snapshot of 10^5 faces.
"""
import math
import re
import struct
import sys

def read(path):
    b = open(path, 'rb').read()
    head_end = b.index(b'<AppendedData')
    head = b[:head_end].decode()
    start = b.index(b'_', head_end) + 1
    arrays = {}
    for m in re.finditer(r'<DataArray type="(\w+)" Name="(\w+)" NumberOfComponents="(\d+)" format="appended" offset="(\d+)"', head):
        t, name, nc, off = m.group(1), m.group(2), int(m.group(3)), int(m.group(4))
        p = start + off
        nbytes = struct.unpack_from('<Q', b, p)[0]
        fmt = {'Float64': 'd', 'Int64': 'q'}[t]
        n = nbytes // 8
        arrays[name] = (nc, struct.unpack_from('<%d%s' % (n, fmt), b, p + 8))
    return arrays

def analyse(path):
    a = read(path)
    conn = a['connectivity'][1]
    nf = len(conn) // 3
    faces = [conn[3*i:3*i+3] for i in range(nf)]
    edges = {}
    for f, t in enumerate(faces):
        for k in range(3):
            edges[(t[k], t[(k+1) % 3])] = f
    nb = [[edges[(t[(k+1) % 3], t[k])] for k in range(3)] for t in faces]
    pts = a['Points'][1]
    def P(i): return (pts[3*i], pts[3*i+1], pts[3*i+2])
    normals = []
    for t in faces:
        p0, p1, p2 = P(t[0]), P(t[1]), P(t[2])
        u = [p1[d]-p0[d] for d in range(3)]; v = [p2[d]-p0[d] for d in range(3)]
        n = (u[1]*v[2]-u[2]*v[1], u[2]*v[0]-u[0]*v[2], u[0]*v[1]-u[1]*v[0])
        l = math.sqrt(sum(x*x for x in n)) or 1.0
        normals.append((n[0]/l, n[1]/l, n[2]/l))
    ang2 = 0.0; ne = 0
    for f in range(nf):
        for g in nb[f]:
            if g > f:
                c = sum(normals[f][d]*normals[g][d] for d in range(3))
                ang2 += math.acos(max(-1.0, min(1.0, c)))**2; ne += 1
    out = {'dihedral_rms': math.sqrt(ang2/ne)}
    for name in ('elastic_tension', 'viscous_tension'):
        nc, v = a[name]
        T = [v[nc*f:nc*f+nc] for f in range(nf)]
        alt = 0.0; ten = 0.0
        for f in range(nf):
            m = [(T[nb[f][0]][c] + T[nb[f][1]][c] + T[nb[f][2]][c]) / 3 for c in range(nc)]
            alt += sum((T[f][c]-m[c])**2 for c in range(nc)); ten += sum(x*x for x in T[f])
        out[name] = math.sqrt(alt/ten) if ten > 0 else float('nan')
    return out

if len(sys.argv) < 2:
    sys.exit(__doc__)
for path in sys.argv[1:]:
    o = analyse(path)
    step = re.search(r'(\d+)\.vtp', path).group(1)
    print(f"{path.split('/')[-3]} step {int(step):>7}: dihedral rms {o['dihedral_rms']:.4f} rad, r elastic {o['elastic_tension']:.3f}, r viscous {o['viscous_tension']:.3f}", flush=True)
