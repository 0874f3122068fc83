// The fluid step of capsflow on an OpenCL device: D3Q19 BGK with Guo forcing, periodic in x
// and y, half-way bounce-back walls moving tangentially in z (Ladd's term), or periodic in z.
//
// One work item per cell: it gathers the post-collision populations f* arriving from its
// neighbours x - c_i, collides them with the cell's force density and stores them, either in
// a second lattice (pull) or in place in the AA pattern (see the step kinds below). Populations are shifted by their rest weights (f_i - w_i), direction after
// direction (the 19 arrays of `cells` values each, cell index x + nx (y + ny z)): the layout of
// the CPU's checkpoints, so a device's state is a checkpoint's bytes as they are.
//
// The collision is the CPU's (src/lattice.rs, `collide_paired`) operation for operation:
// the same pairing of opposite directions, the same order of sums, the same constants
// rounded the same way and the same fused multiply-adds, with contraction off so that the
// compiler adds no others. A step therefore gives the CPU's populations bit for bit.
//
// STORE_F32 selects f32 storage, computed where the CPU computes it in f32 (its vector rows)
// in f32 and elsewhere in f64; otherwise storage and arithmetic are f64. The force field, the
// step velocity and the wall exchange are f64 either way.

#pragma OPENCL FP_CONTRACT OFF
#pragma OPENCL EXTENSION cl_khr_fp64 : enable

#ifdef STORE_F32
typedef float st;
#else
typedef double st;
#endif

__constant int CX[19] = {0, 1, -1, 0, 0, 0, 0, 1, -1, 1, -1, 1, -1, 1, -1, 0, 0, 0, 0};
__constant int CY[19] = {0, 0, 0, 1, -1, 0, 0, 1, -1, -1, 1, 0, 0, 0, 0, 1, -1, 1, -1};
__constant int CZ[19] = {0, 0, 0, 0, 0, 1, -1, 0, 0, 0, 0, 1, -1, -1, 1, 1, -1, -1, 1};
__constant int OPP[19] = {0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15, 18, 17};
__constant double WT[19] = {
    1.0 / 3.0,  1.0 / 18.0, 1.0 / 18.0, 1.0 / 18.0, 1.0 / 18.0, 1.0 / 18.0, 1.0 / 18.0,
    1.0 / 36.0, 1.0 / 36.0, 1.0 / 36.0, 1.0 / 36.0, 1.0 / 36.0, 1.0 / 36.0, 1.0 / 36.0,
    1.0 / 36.0, 1.0 / 36.0, 1.0 / 36.0, 1.0 / 36.0, 1.0 / 36.0};
// Slot of a wall-crossing direction in the wall-exchange buffer: the five directions with
// c_z = +1 arrive through the bottom wall (slots 0..4, in direction order), the five with
// c_z = -1 through the top wall (slots 5..9 with the offset added in the kernel).
__constant int WSLOT[19] = {-1, -1, -1, -1, -1, 0, 0, -1, -1, -1, -1, 1, 1, 2, 2, 3, 3, 4, 4};

// c_i . v as the CPU forms it: the first non-zero component taken as is (or negated), the
// others added or subtracted in order; and the collision of one cell (the CPU's
// `collide_paired`), both defined for a real type R with the suffix N.
#define DEFINE_COLLIDE(R, N)                                                                 \
    inline R dotc_##N(int i, R v0, R v1, R v2) {                                             \
        const int c[3] = {CX[i], CY[i], CZ[i]};                                              \
        const R v[3] = {v0, v1, v2};                                                         \
        R acc = (R)0.0;                                                                      \
        int first = 1;                                                                       \
        for (int a = 0; a < 3; a++) {                                                        \
            if (c[a] == 1) {                                                                 \
                acc = first ? v[a] : acc + v[a];                                             \
                first = 0;                                                                   \
            } else if (c[a] == -1) {                                                         \
                acc = acc - v[a];                                                            \
                first = 0;                                                                   \
            }                                                                                \
        }                                                                                    \
        return acc;                                                                          \
    }                                                                                        \
    inline void collide_##N(R* fl, const R* F, const int forced, const double omega,         \
                            const double omega_m, R* u) {                                    \
        R drho = fl[0];                                                                      \
        R j[3] = {(R)0.0, (R)0.0, (R)0.0};                                                   \
        for (int i = 1; i < 19; i += 2) {                                                    \
            drho += fl[i] + fl[i + 1];                                                       \
            const R d = fl[i] - fl[i + 1];                                                   \
            const int c[3] = {CX[i], CY[i], CZ[i]};                                          \
            for (int a = 0; a < 3; a++) {                                                    \
                if (c[a] == 1) {                                                             \
                    j[a] += d;                                                               \
                } else if (c[a] == -1) {                                                     \
                    j[a] = j[a] - d;                                                         \
                }                                                                            \
            }                                                                                \
        }                                                                                    \
        const R rho = drho + (R)1.0;                                                         \
        const R inv_rho = (R)1.0 / rho;                                                      \
        for (int a = 0; a < 3; a++)                                                          \
            u[a] = forced ? fma(F[a], (R)0.5, j[a]) * inv_rho : j[a] * inv_rho;             \
        const R usq15 = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]) * (R)1.5;                  \
        const R keep = (R)(1.0 - omega);                                                     \
        const double pre = 1.0 - 0.5 * omega;                                                \
        const double pre_m = 1.0 - 0.5 * omega_m;                                            \
        const int bgk = omega_m == omega;                                                    \
        const R half_p = (R)(-0.5 * omega);                                                  \
        const R half_m = (R)(-0.5 * omega_m);                                                \
        const R uf3 = forced ? (u[0] * F[0] + u[1] * F[1] + u[2] * F[2]) * (R)3.0 : (R)0.0;  \
        R kk[3], bb[3], cc[3];                                                               \
        const double wcls[3] = {WT[0], WT[1], WT[7]};                                        \
        for (int k = 0; k < 3; k++) {                                                        \
            const double ow = omega * wcls[k];                                               \
            const R base = (drho - rho * usq15) * (R)ow;                                     \
            kk[k] = forced ? base - uf3 * (R)(pre * wcls[k]) : base;                         \
            bb[k] = rho * (R)(4.5 * ow);                                                     \
            cc[k] = rho * (R)(3.0 * (omega_m * wcls[k]));                                    \
        }                                                                                    \
        fl[0] = fma(fl[0], keep, kk[0]);                                                     \
        for (int i = 1; i < 19; i += 2) {                                                    \
            const int k = i < 7 ? 1 : 2;                                                     \
            const R cu = dotc_##N(i, u[0], u[1], u[2]);                                      \
            R even, odd;                                                                     \
            if (forced) {                                                                    \
                const R cf = dotc_##N(i, F[0], F[1], F[2]);                                  \
                const R t = fma(bb[k], cu, cf * (R)(9.0 * pre * WT[i]));                     \
                even = fma(cu, t, kk[k]);                                                    \
                odd = fma(cc[k], cu, cf * (R)(3.0 * pre_m * WT[i]));                         \
            } else {                                                                         \
                even = fma(bb[k] * cu, cu, kk[k]);                                           \
                odd = cc[k] * cu;                                                            \
            }                                                                                \
            if (bgk) {                                                                       \
                fl[i] = fma(fl[i], keep, even + odd);                                        \
                fl[i + 1] = fma(fl[i + 1], keep, even - odd);                                \
            } else {                                                                         \
                const R a = fma(fl[i] + fl[i + 1], half_p, even);                            \
                const R b = fma(fl[i] - fl[i + 1], half_m, odd);                             \
                fl[i] = fl[i] + (a + b);                                                     \
                fl[i + 1] = fl[i + 1] + (a - b);                                             \
            }                                                                                \
        }                                                                                    \
    }

DEFINE_COLLIDE(double, d)
#ifdef STORE_F32
DEFINE_COLLIDE(float, f)
#endif

// The step kinds (`mode`), as on the CPU (src/fluid/aa.rs): PULL from `f` into `g` (two
// lattices); the AA pattern in place (`f` and `g` the same buffer), AA_NEIGHBOUR from the
// canonical layout (pull from the neighbours, store each f*_i into the slot the opposite
// direction came from, or through a wall into the cell's own slot i) and AA_LOCAL from the
// swapped layout (every population from the cell's own slot of the opposite direction, stored
// in its own slot). Each cell reads and writes the same 19 slots, so the cells are
// independent in every kind.
#define PULL 0
#define AA_NEIGHBOUR 1
#define AA_LOCAL 2

kernel void lb_step(global const st* f, global st* g, global const double* force,
                    global const int* slot, global double* vel, const int keep_vel,
                    global double* wallx, const int nx, const int ny, const int nz,
                    const double omega, const double omega_m, const int mode, const int wall_bot,
                    const int wall_top,
                    const double ubx, const double uby, const double ubz, const double utx,
                    const double uty, const double utz) {
    const int x = get_global_id(0);
    const int y = get_global_id(1);
    const int z = get_global_id(2);
    if (x >= nx || y >= ny || z >= nz) return;
    const size_t plane = (size_t)nx * (size_t)ny;
    const size_t cells = plane * (size_t)nz;
    const size_t idx = (size_t)x + (size_t)nx * ((size_t)y + (size_t)ny * (size_t)z);
    const size_t col = (size_t)x + (size_t)nx * (size_t)y;

    // The arriving populations, in f64 (exact for either storage).
    double fd[19];
    for (int i = 0; i < 19; i++) {
        const int zs = z - CZ[i];
        if ((zs < 0 && wall_bot) || (zs >= nz && wall_top)) {
            const int bottom = zs < 0;
            const double uwx = bottom ? ubx : utx;
            const double uwy = bottom ? uby : uty;
            const double uwz = bottom ? ubz : utz;
            const double ladd =
                6.0 * WT[i] * ((double)CX[i] * uwx + (double)CY[i] * uwy + (double)CZ[i] * uwz);
            const double fo = (double)f[(size_t)OPP[i] * cells + idx];
            const double o = fo + ladd;
            fd[i] = o;
            wallx[(size_t)(WSLOT[i] + (bottom ? 0 : 5)) * plane + col] = fo + o;
        } else if (mode == AA_LOCAL) {
            fd[i] = (double)f[(size_t)OPP[i] * cells + idx];
        } else {
            const int xs = (x - CX[i] + nx) % nx;
            const int ys = (y - CY[i] + ny) % ny;
            const int zw = (zs + nz) % nz;
            fd[i] = (double)f[(size_t)i * cells + (size_t)xs +
                              (size_t)nx * ((size_t)ys + (size_t)ny * (size_t)zw)];
        }
    }
    // Where each new f*_i goes.
    size_t out[19];
    for (int i = 0; i < 19; i++) {
        const int zt = z + CZ[i];
        if (mode == AA_NEIGHBOUR && !((zt < 0 && wall_bot) || (zt >= nz && wall_top))) {
            const int xt = (x + CX[i] + nx) % nx;
            const int yt = (y + CY[i] + ny) % ny;
            const int zw = (zt + nz) % nz;
            out[i] = (size_t)OPP[i] * cells + (size_t)xt +
                     (size_t)nx * ((size_t)yt + (size_t)ny * (size_t)zw);
        } else {
            out[i] = (size_t)i * cells + idx;
        }
    }
    // The forced rows' force and step velocity are packed: row y + ny z sits at slot
    // `slot[row]` (-1: no force), so the host moves only those rows, in one transfer each way.
    const int row_slot = slot[y + ny * z];
    const int forced = row_slot >= 0;
    const size_t pidx = 3 * ((size_t)(forced ? row_slot : 0) * (size_t)nx + (size_t)x);
    const double Fd[3] = {forced ? force[pidx] : 0.0, forced ? force[pidx + 1] : 0.0,
                          forced ? force[pidx + 2] : 0.0};
    double u[3];
#ifdef STORE_F32
    // As the CPU: f64 arithmetic in the planes with wall links and in narrow boxes (its
    // row-block path, nx < 16), f32 elsewhere (its vector rows).
    const int wide = nx >= 16 && !((z == 0 && wall_bot) || (z == nz - 1 && wall_top));
    if (wide) {
        float ff[19], Ff[3] = {(float)Fd[0], (float)Fd[1], (float)Fd[2]}, uf[3];
        for (int i = 0; i < 19; i++) ff[i] = (float)fd[i];
        collide_f(ff, Ff, forced, omega, omega_m, uf);
        for (int i = 0; i < 19; i++) g[out[i]] = ff[i];
        for (int a = 0; a < 3; a++) u[a] = (double)uf[a];
    } else {
        collide_d(fd, Fd, forced, omega, omega_m, u);
        for (int i = 0; i < 19; i++) g[out[i]] = (st)fd[i];
    }
#else
    collide_d(fd, Fd, forced, omega, omega_m, u);
    for (int i = 0; i < 19; i++) g[out[i]] = fd[i];
#endif
    if (forced && keep_vel) {
        vel[pidx] = u[0];
        vel[pidx + 1] = u[1];
        vel[pidx + 2] = u[2];
    }
}

// The bandwidth roofline of the device: one read and one write per element.
kernel void copy(global const double* a, global double* b) {
    const size_t i = get_global_id(0);
    b[i] = a[i];
}

// The immersed boundary's spreading, gathered by cell (the CPU's `FusedSpread::add_row`, sum
// for sum): one work item per cell of the forced rows, row `rows[k]` in slot k. The cell's
// force is the uniform part (g0, g1, g2) plus, by start plane (z - W + 1 up to z), start row
// (ascending) and node order, each stencil record of that bucket that covers it. A record
// (3 W + 4 doubles) holds the stencil's first x cell, its W weights along x, y and z, and the
// node's force; bucket r (row y + ny z where the stencil starts) holds records
// start[r] .. start[r + 1] - 1. No atomics: the field is the same on every run.
kernel void spread_gather(global const double* rec, global const uint* start,
                          global const int* rows, global double* force, const int nx,
                          const int ny, const int nz, const int periodic_z, const int w,
                          const double g0, const double g1, const double g2) {
    const int x = get_global_id(0);
    const int k = get_global_id(1);
    if (x >= nx) return;
    const int row = rows[k];
    const int y = row % ny;
    const int z = row / ny;
    const int stride = 3 * w + 4;
    // The start rows whose stencils reach row y, each once, ascending.
    int starts[4];
    int n = 0;
    for (int dy = 0; dy < w; dy++) {
        const int r = (y + ny * w - dy) % ny;
        int seen = 0;
        for (int i = 0; i < n; i++) seen |= starts[i] == r;
        if (!seen) starts[n++] = r;
    }
    for (int i = 1; i < n; i++) {
        const int v = starts[i];
        int j = i - 1;
        while (j >= 0 && starts[j] > v) {
            starts[j + 1] = starts[j];
            j--;
        }
        starts[j + 1] = v;
    }
    double acc0 = g0, acc1 = g1, acc2 = g2;
    for (int dz = w - 1; dz >= 0; dz--) {
        const int p = z - dz;
        int plane;
        if (p >= 0) {
            plane = p;
        } else if (periodic_z) {
            plane = p + nz;
        } else {
            continue;
        }
        const int c = (z + nz - plane) % nz;
        for (int i = 0; i < n; i++) {
            const int r = starts[i];
            const size_t bucket = (size_t)r + (size_t)ny * (size_t)plane;
            const int b = (y + ny - r) % ny;
            for (uint q = start[bucket]; q < start[bucket + 1]; q++) {
                global const double* s = rec + (size_t)q * (size_t)stride;
                int a = x - (int)s[0];
                if (a < 0) a += nx;
                if (a < w) {
                    const double wyz = s[1 + w + b] * s[1 + 2 * w + c];
                    const double wt = s[1 + a] * wyz;
                    acc0 += wt * s[1 + 3 * w];
                    acc1 += wt * s[2 + 3 * w];
                    acc2 += wt * s[3 + 3 * w];
                }
            }
        }
    }
    const size_t o = 3 * ((size_t)k * (size_t)nx + (size_t)x);
    force[o] = acc0;
    force[o + 1] = acc1;
    force[o + 2] = acc2;
}

// The interpolation of the step velocity to the nodes, from the same records (the nodes have
// not moved since the spreading): the CPU's `interpolate_rows`, sum for sum,
// u = sum_c sum_b sum_a (w_a (w_b w_c)) u(a, b, c). One work item per record; its bucket (the
// stencil's first row and plane) is found by bisection in `start`. The velocity is read from
// the packed rows of the step (`slot`, `vel`), where every stencil row is forced.
kernel void interpolate_records(global const double* rec, global const uint* start,
                                const int buckets, global const int* slot,
                                global const double* vel, global double* out, const uint n_rec,
                                const int nx, const int ny, const int nz, const int w) {
    const uint q = get_global_id(0);
    if (q >= n_rec) return;
    int lo = 0, hi = buckets;
    while (hi - lo > 1) {
        const int mid = (lo + hi) / 2;
        if (start[mid] <= q) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    const int y0 = lo % ny;
    const int z0 = lo / ny;
    const int stride = 3 * w + 4;
    global const double* s = rec + (size_t)q * (size_t)stride;
    const int x0 = (int)s[0];
    double acc0 = 0.0, acc1 = 0.0, acc2 = 0.0;
    for (int c = 0; c < w; c++) {
        int zc = z0 + c;
        if (zc >= nz) zc -= nz;
        for (int b = 0; b < w; b++) {
            int yb = y0 + b;
            if (yb >= ny) yb -= ny;
            const double wyz = s[1 + w + b] * s[1 + 2 * w + c];
            const size_t row = (size_t)slot[yb + ny * zc];
            for (int a = 0; a < w; a++) {
                int xa = x0 + a;
                if (xa >= nx) xa -= nx;
                const double wt = s[1 + a] * wyz;
                const size_t v = 3 * (row * (size_t)nx + (size_t)xa);
                acc0 += wt * vel[v];
                acc1 += wt * vel[v + 1];
                acc2 += wt * vel[v + 2];
            }
        }
    }
    out[3 * (size_t)q] = acc0;
    out[3 * (size_t)q + 1] = acc1;
    out[3 * (size_t)q + 2] = acc2;
}
