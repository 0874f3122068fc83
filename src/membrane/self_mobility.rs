//! Semi-implicit node move for the membrane viscosity: the stiff part of the Maxwell branch is
//! taken implicitly against the kernel's self-mobility.
//!
//! **Why.** In the explicit coupled step a node's viscous force φ_v is computed from the positions
//! at the start of the step, spread, and the node then moves with the interpolated fluid
//! velocity. At the node scale the Maxwell branch is a spring of modulus E_M (for Δt ≪ t_M) or
//! a dashpot μ_m/Δt (Kelvin–Voigt), far stiffer than anything the fluid resists there: the
//! two-point kernel hardly passes node-scale force patterns to the lattice, so nothing damps
//! them, and the step tolerates only E_M ≲ 0.1 μ/Δx (measured; docs/validation.md).
//!
//! **What.** The part of a node's velocity that its own force produces within the step is
//! roughly m_i φ_i with the self-mobility m_i = Σ_x Δ(x_i − x)² / ρ₀ (the kernel's weights
//! squared: a force spread with Δ and the velocity read back with Δ). The viscous force the node
//! will carry at the end of the step is, linearised in the node's displacement Δx,
//!
//!   φ_v⁺ ≈ a φ_v − G K Δx,     a = e^{−Δt/t_M},  G = (1 − a) μ_m/Δt,
//!
//! K the membrane's tangent operator at unit modulus (below). The node move takes that change
//! of force implicitly against the self-mobility,
//!
//!   Δx = u Δt + M (φ_v⁺ − φ_v)   ⇔   (M⁻¹ + G K) Δx = M⁻¹ u Δt − (1 − a) φ_v,      (★)
//!
//! M = diag(m_i), u the interpolated velocity. For a stiff node-scale mode the correction
//! cancels the node's own explicit response (a linear single-node model gives the amplification
//! factor (m − m_true) G k / (1 + m G k) instead of 1 − m_true G k), so any E_M and even the
//! Kelvin–Voigt limit are stable at the node scale. For smooth motion φ_v changes by O(Δt) per
//! step and the correction is a slip of order m·|φ_v⁺ − φ_v|; summed over a run it displaces a
//! node relative to the fluid by at most m·|φ_v|, which vanishes like the force per node (∝ the
//! face area) under mesh refinement. Rigid motions are untouched (K annihilates them and
//! φ_v is unchanged by them).
//!
//! **The tangent operator.** With F the face's deformation gradient, C = FᵀF, J = √det C, and a
//! nodal displacement field w with δF = Σ_i w_i ⊗ ∇₀N_i, the Maxwell step changes C by
//! δC = FᵀδF + δFᵀF and S_M by G·J C⁻¹ δC C⁻¹ (the Kelvin–Voigt target,
//! [`super::maxwell_viscosity`]). The nodal forces change by −A0 F δS ∇₀N_i; K w is minus that
//! sum. K is symmetric positive semi-definite: w·K w = Σ_f A0 ½ δC : J C⁻¹ δC C⁻¹ ≥ 0 (the
//! dissipation of the rate δC), with the rigid motions as its null space. The term δF S_M (the
//! stress already carried) is left out: it is O(|S_M|/G) smaller and indefinite.
//!
//! (★) is symmetric positive definite; it is solved per capsule by conjugate gradients with a
//! block-Jacobi preconditioner (the node's own 3×3 block I/m_i + G K_ii), starting from the
//! explicit move Δx = u Δt plus the slip of the previous step (the warm start: the slip changes
//! by O(Δt) per step, so the iterations follow only its change). At the paper's settings
//! (G = E_M ≈ 0.2 μ) m G λ_max(K) ≈ 1, so a handful of iterations reach 10⁻¹⁰; the default
//! stop is a relative residual of 10⁻⁴ ([`TOLERANCE`]).

// The CG vector updates read best with node and axis indices.
#![allow(clippy::needless_range_loop)]

use super::law::{deformation_gradient, pk1, pk1_to_nodal_forces};
use super::mesh::{block_faces, corner_lanes, corners};
use super::reference::{FaceRef, Reference};
use super::tensor::{cross, scale3, sub3, transpose8, Lanes, Mat32, Real, Sym2, LANES};

/// How nodes move when the membrane is viscous.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", tag = "scheme")]
pub enum ViscousMove {
    /// x ← x + u Δt, the viscous force lagged one step (the classical explicit coupling).
    Explicit,
    /// The stiff part of the Maxwell branch implicit against the kernel's self-mobility
    /// m_i = scale · Σ_x Δ(x_i − x)² / ρ₀ (module docs), solved with at most `iterations`
    /// conjugate-gradient iterations per step, stopped at the relative residual `tolerance`.
    /// With `two_step_mean` the move reads the mean of the interpolated velocities of this
    /// step and the one before ([`crate::membrane::Capsules::two_step_mean`]) instead of this
    /// step's.
    SelfMobility {
        scale: f64,
        iterations: usize,
        tolerance: f64,
        #[serde(default)]
        two_step_mean: bool,
    },
}

/// Per-face data frozen during one solve: F, C⁻¹ and J.
#[derive(Clone, Copy, Debug, Default)]
pub struct FrozenFace {
    f: Mat32,
    ci: Sym2,
    j: f64,
}

/// What one solve did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SolveStats {
    /// Conjugate-gradient iterations.
    pub iterations: usize,
    /// Final residual relative to the right-hand side, in the preconditioner's norm (after
    /// an early stop, the bound that allowed it).
    pub residual: f64,
    /// Whether the warm start was accepted by the bounds, without the preconditioner.
    pub early_stop: bool,
}

/// What semi-implicit moves did, summed over capsule solves (one per capsule and step).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MoveStats {
    /// Capsule solves.
    pub solves: u64,
    /// Conjugate-gradient iterations, summed over the solves.
    pub iterations: u64,
    /// Most iterations of any one solve.
    pub max_iterations: usize,
    /// Solves that the bounds stopped at the warm start ([`SolveStats::early_stop`]).
    pub early_stops: u64,
}

impl MoveStats {
    /// One solve's counts.
    pub fn of(st: &SolveStats) -> Self {
        MoveStats {
            solves: 1,
            iterations: st.iterations as u64,
            max_iterations: st.iterations,
            early_stops: u64::from(st.early_stop),
        }
    }

    /// The counts of both.
    pub fn merge(self, o: Self) -> Self {
        MoveStats {
            solves: self.solves + o.solves,
            iterations: self.iterations + o.iterations,
            max_iterations: self.max_iterations.max(o.max_iterations),
            early_stops: self.early_stops + o.early_stops,
        }
    }
}

/// Default relative residual (in the preconditioner's norm, relative to the right-hand side)
/// at which the solve stops. The right-hand side is dominated by M⁻¹ u Δt, which the
/// explicit start already meets, so this bounds the error of the slip against the whole
/// move. Measured (docs/validation.md §2): on the quick capsule at Ca = 1, Bq = 50 over
/// 20 t*, 10⁻⁴ against 10⁻¹⁰ moves D by at most 1.6·10⁻⁵ (10⁻⁶: 8.5·10⁻⁸), D̄ by 0.003 %,
/// t_L by 0.03 %; the dense φ = 0.25 test is unchanged to its printed digits; the move
/// costs 131 ms instead of 400 ms per step at φ = 0.4, Bq = 50 (128³, 400 capsules).
pub const TOLERANCE: f64 = 1e-4;
/// How far inside the exact stop the early stop's bounds must be. The bounds are sums of n
/// positive terms, good to about n·ε ≈ 10⁻¹³ relative for n ≈ 10³ nodes. The exact test's
/// r·P⁻¹r and b·P⁻¹b are sums of quadratic forms of the inverses of symmetric
/// positive-definite 3×3 blocks, each good to about its condition number
/// 1 + m_i G λ_max(K_ii) times ε: below 10⁻¹¹ relative for conditions up to 10⁴ (an
/// estimate for the Kelvin–Voigt limit at Bq = 50 and R = 8, G = μ_m ≈ 67, m_i ≤ 1 and
/// λ_max ≈ 10, gives about 7·10²). 10⁻⁶ leaves five orders of magnitude. (A factor 2 until
/// 2026-12-24; the same moves, with more early stops.)
pub const EARLY_STOP_MARGIN: f64 = 1.0 - 1e-6;
/// Default most iterations per solve.
pub const MAX_ITERATIONS: usize = 200;

/// Freezes F, C⁻¹ and J of every face at positions `x`.
pub fn freeze(
    reference: &Reference,
    faces: &[[u32; 3]],
    x: &[[f64; 3]],
    out: &mut Vec<FrozenFace>,
) {
    out.clear();
    out.extend(faces.iter().zip(&reference.faces).map(|(f, r)| {
        let fg = deformation_gradient(&corners(x, f), r);
        let c = super::law::cauchy_green(&fg);
        FrozenFace {
            f: fg,
            ci: c.inverse(),
            j: c.det().sqrt(),
        }
    }));
}

/// [`FrozenFace`] of `LANES` consecutive faces, one per lane, for [`tangent_apply_lanes`].
#[derive(Clone, Copy, Debug)]
pub struct FrozenLanes {
    f: Mat32<Lanes>,
    ci: Sym2<Lanes>,
    j: Lanes,
}

/// The frozen faces in blocks of `LANES` (the last block's padding lanes repeat its last face).
pub fn freeze_lanes(frozen: &[FrozenFace], out: &mut Vec<FrozenLanes>) {
    out.clear();
    let n = frozen.len();
    out.extend((0..n.div_ceil(LANES)).map(|b| {
        let at = |l: usize| &frozen[(b * LANES + l).min(n - 1)];
        FrozenLanes {
            f: std::array::from_fn(|a| std::array::from_fn(|k| Lanes::from_fn(|l| at(l).f[a][k]))),
            ci: Sym2::new(
                Lanes::from_fn(|l| at(l).ci.xx),
                Lanes::from_fn(|l| at(l).ci.xy),
                Lanes::from_fn(|l| at(l).ci.yy),
            ),
            j: Lanes::from_fn(|l| at(l).j),
        }
    }));
}

/// [`freeze`] and [`freeze_lanes`] in one pass, `LANES` faces at a time as in the force
/// pass (bitwise the same lanes: each lane does the scalar operations of its face): what the
/// solve's full path needs when [`start_pass`] was told not to keep its frozen faces.
fn freeze_lanes_direct(
    reference: &Reference,
    faces: &[[u32; 3]],
    x: &[[f64; 3]],
    frozen: &mut Vec<FrozenLanes>,
) {
    frozen.clear();
    for b in 0..faces.len().div_ceil(LANES) {
        let (fs, _) = block_faces(faces, b);
        let r = reference.lanes_of(b);
        let f = deformation_gradient(&corner_lanes(x, &fs), &r);
        let c = super::law::cauchy_green(&f);
        frozen.push(FrozenLanes {
            f,
            ci: c.inverse(),
            j: c.det().sqrt(),
        });
    }
}

/// [`freeze_lanes_direct`] and the traces of K's diagonal blocks (Σ_faces∋k 3 A0 J g·C⁻¹g,
/// summed in face order) for the solve's early stop. (The solve does this inside
/// [`start_pass`].)
#[cfg(test)]
fn freeze_lanes_with_traces(
    reference: &Reference,
    faces: &[[u32; 3]],
    x: &[[f64; 3]],
    frozen: &mut Vec<FrozenLanes>,
    traces: &mut Vec<f64>,
) {
    freeze_lanes_direct(reference, faces, x, frozen);
    traces.clear();
    traces.resize(x.len(), 0.0);
    for (b, fl) in frozen.iter().enumerate() {
        let (fs, m) = block_faces(faces, b);
        let t = face_traces(fl.ci, fl.j, &reference.lanes_of(b));
        for (l, face) in fs.iter().enumerate().take(m) {
            for k in 0..3 {
                traces[face[k] as usize] += t[k].0[l];
            }
        }
    }
}

/// The start of a solve in one pass over the faces, `LANES` at a time: the faces frozen at `x`
/// and the traces of K's diagonal blocks (Σ_faces∋k 3 A0 J g·C⁻¹g, summed in face order, for
/// the early stop), `kw` = K `w` for those faces (as
/// [`tangent_apply_lanes`]), and `grad` = ∂V/∂x at the explicitly moved nodes x + `u` about the
/// first of them (as [`super::volume::add_volume_gradient`] with coefficient 1, for the slip's
/// volume projection). Bitwise those three passes, as every lane does its face's scalar
/// operations and the nodal sums run in the same face and corner order; it reads each face's
/// corners and reference once instead of three times. With `keep_frozen` false the frozen
/// faces are not stored (`frozen` is left empty): a solve that the early stop ends never reads
/// them, and storing them costs 80 B per face.
#[allow(clippy::too_many_arguments)]
pub fn start_pass(
    reference: &Reference,
    faces: &[[u32; 3]],
    x: &[[f64; 3]],
    u: &[[f64; 3]],
    w: &[[f64; 3]],
    keep_frozen: bool,
    frozen: &mut Vec<FrozenLanes>,
    acc: &mut Vec<Lanes>,
    inp: &mut Vec<Lanes>,
    last: &mut Vec<f64>,
    traces: &mut Vec<f64>,
    kw: &mut [[f64; 3]],
    grad: &mut Vec<[f64; 3]>,
) {
    let n = x.len();
    frozen.clear();
    acc.clear();
    acc.resize(n, Lanes::splat(0.0));
    if n == 0 {
        traces.clear();
        grad.clear();
        return;
    }
    let o: [Lanes; 3] = std::array::from_fn(|d| Lanes::splat(x[0][d] + u[0][d]));
    let sixth = Lanes::splat(1.0 / 6.0);
    // each node's inputs in one record, x, w and the first two components of x + u (the
    // third in `last`), so that a corner's lanes come from 8 vector loads and a transpose
    inp.clear();
    inp.extend(
        x.iter().zip(u).zip(w).map(|((p, v), d)| {
            Lanes([p[0], p[1], p[2], d[0], d[1], d[2], p[0] + v[0], p[1] + v[1]])
        }),
    );
    last.clear();
    last.extend(x.iter().zip(u).map(|(p, v)| p[2] + v[2]));
    for b in 0..faces.len().div_ceil(LANES) {
        let (fs, m) = block_faces(faces, b);
        let r = reference.lanes_of(b);
        let mut xl = [[Lanes::splat(0.0); 3]; 3];
        let mut wl = xl;
        let mut mv = xl;
        for k in 0..3 {
            let c = transpose8(&std::array::from_fn(|l| inp[fs[l][k] as usize]));
            xl[k] = [c[0], c[1], c[2]];
            wl[k] = [c[3], c[4], c[5]];
            mv[k] = [c[6], c[7], Lanes::from_fn(|l| last[fs[l][k] as usize])];
        }
        let f = deformation_gradient(&xl, &r);
        let c = super::law::cauchy_green(&f);
        let (ci, j) = (c.inverse(), c.det().sqrt());
        let t = face_traces(ci, j, &r);
        let df = deformation_gradient(&wl, &r);
        let phi = tangent_face(&f, ci, j, &df, &r);
        let (a0, b0, c0) = (sub3(mv[0], o), sub3(mv[1], o), sub3(mv[2], o));
        let g = [cross(b0, c0), cross(c0, a0), cross(a0, b0)].map(|v| scale3(v, sixth));
        // one record per corner and lane: K w = −δφ (a − b is a + (−b) exactly), the
        // volume gradient and the trace, added to the corner's record with one vector add
        // (face by face as before, so each node sums in the same order)
        let rec: [[Lanes; LANES]; 3] = std::array::from_fn(|k| {
            transpose8(&[
                -phi[k][0],
                -phi[k][1],
                -phi[k][2],
                g[k][0],
                g[k][1],
                g[k][2],
                t[k],
                Lanes::splat(0.0),
            ])
        });
        for (l, face) in fs.iter().enumerate().take(m) {
            for k in 0..3 {
                let a = &mut acc[face[k] as usize];
                *a = *a + rec[k][l];
            }
        }
        if keep_frozen {
            frozen.push(FrozenLanes { f, ci, j });
        }
    }
    traces.clear();
    traces.extend(acc.iter().map(|a| a.0[6]));
    grad.clear();
    grad.extend(acc.iter().map(|a| [a.0[3], a.0[4], a.0[5]]));
    for (q, a) in kw.iter_mut().zip(acc.iter()) {
        *q = [a.0[0], a.0[1], a.0[2]];
    }
}

/// The scalar faces of lane-frozen faces (for the full path's preconditioner).
fn unfreeze_lanes(frozen: &[FrozenLanes], n_faces: usize, out: &mut Vec<FrozenFace>) {
    out.clear();
    out.extend((0..n_faces).map(|i| {
        let (z, l) = (&frozen[i / LANES], i % LANES);
        FrozenFace {
            f: std::array::from_fn(|a| std::array::from_fn(|k| z.f[a][k].0[l])),
            ci: Sym2::new(z.ci.xx.0[l], z.ci.xy.0[l], z.ci.yy.0[l]),
            j: z.j.0[l],
        }
    }));
}

/// One face's terms 3 A0 J g·C⁻¹g of its corners' traces tr K_kk (the derivation is at
/// `diagonal_traces`).
#[inline(always)]
fn face_traces<T: Real>(ci: Sym2<T>, j: T, r: &FaceRef<T>) -> [T; 3] {
    let w = T::splat(3.0) * r.a0 * j;
    std::array::from_fn(|k| {
        let g = r.grad[k];
        w * (g[0] * (ci.xx * g[0] + ci.xy * g[1]) + g[1] * (ci.xy * g[0] + ci.yy * g[1]))
    })
}

/// Entry (k, l) of FᵀδF (a function, not a closure, so that it is always inlined).
#[inline(always)]
fn ft_df<T: Real>(f: &Mat32<T>, df: &Mat32<T>, k: usize, l: usize) -> T {
    f[0][k] * df[0][l] + f[1][k] * df[1][l] + f[2][k] * df[2][l]
}

/// One face's δφ for the displacement gradient δF: δC = FᵀδF + δFᵀF, δS = J C⁻¹ δC C⁻¹ and
/// the nodal forces of F δS; generic over the scalar, so that the scalar and the lane products
/// give bitwise the same face terms.
#[inline(always)]
fn tangent_face<T: Real>(
    f: &Mat32<T>,
    ci: Sym2<T>,
    j: T,
    df: &Mat32<T>,
    r: &FaceRef<T>,
) -> [[T; 3]; 3] {
    let two = T::splat(2.0);
    let dc = Sym2::new(
        two * ft_df(f, df, 0, 0),
        ft_df(f, df, 0, 1) + ft_df(f, df, 1, 0),
        two * ft_df(f, df, 1, 1),
    );
    let ds = ci.sandwich(dc).scale(j);
    pk1_to_nodal_forces(&pk1(f, ds), r)
}

/// [`tangent_apply`] on `LANES` faces at a time (the layout of the force pass): bitwise the
/// same result, as each lane does the scalar operations of its face and the nodal sums are
/// taken in the same face and corner order. `frozen` comes from [`freeze_lanes`].
pub fn tangent_apply_lanes(
    reference: &Reference,
    faces: &[[u32; 3]],
    frozen: &[FrozenLanes],
    w: &[[f64; 3]],
    out: &mut [[f64; 3]],
) {
    out.iter_mut().for_each(|o| *o = [0.0; 3]);
    for (b, fz) in frozen.iter().enumerate() {
        let (fs, m) = block_faces(faces, b);
        let r = reference.lanes_of(b);
        let wl = corner_lanes(w, &fs);
        let df = deformation_gradient(&wl, &r);
        let phi = tangent_face(&fz.f, fz.ci, fz.j, &df, &r);
        for (l, f) in fs.iter().enumerate().take(m) {
            for k in 0..3 {
                let o = &mut out[f[k] as usize];
                // K w = −δφ
                o[0] -= phi[k][0].0[l];
                o[1] -= phi[k][1].0[l];
                o[2] -= phi[k][2].0[l];
            }
        }
    }
}

/// out = K w, the unit-modulus tangent of the Maxwell branch (module docs), for the faces frozen
/// in `frozen` (one face at a time; the solve uses [`tangent_apply_lanes`]).
pub fn tangent_apply(
    reference: &Reference,
    faces: &[[u32; 3]],
    frozen: &[FrozenFace],
    w: &[[f64; 3]],
    out: &mut [[f64; 3]],
) {
    out.iter_mut().for_each(|o| *o = [0.0; 3]);
    for ((f, r), fz) in faces.iter().zip(&reference.faces).zip(frozen) {
        let df = deformation_gradient(&corners(w, f), r);
        let phi = tangent_face(&fz.f, fz.ci, fz.j, &df, r);
        for k in 0..3 {
            let o = &mut out[f[k] as usize];
            // K w = −δφ
            o[0] -= phi[k][0];
            o[1] -= phi[k][1];
            o[2] -= phi[k][2];
        }
    }
}

/// The 3×3 diagonal blocks of K (node i's own stiffness), for the block-Jacobi
/// preconditioner, in closed form. For a unit displacement e_a of corner k with g = ∇₀N_k,
/// δF = e_a ⊗ g, δC = f_a gᵀ + g f_aᵀ (f_a the a-th row of F), and the force change at the same
/// corner is A0 F δS g with δS = J C⁻¹ δC C⁻¹. With h = C⁻¹ g, v = F h and the tangent-plane
/// projector P = F C⁻¹ Fᵀ this is
///
///   K_kk[b][a] = Σ_faces∋k A0 J ( (g·h) P_ba + v_b v_a ),
///
/// symmetric, one rank-one update and one scaled projector per corner instead of nine
/// stress evaluations. The test beside checks it against the matrix-free product.
fn diagonal_blocks(
    reference: &Reference,
    faces: &[[u32; 3]],
    frozen: &[FrozenFace],
    out: &mut [[[f64; 3]; 3]],
) {
    out.iter_mut().for_each(|b| *b = [[0.0; 3]; 3]);
    for ((f, r), fz) in faces.iter().zip(&reference.faces).zip(frozen) {
        let (ci, fm) = (fz.ci, fz.f);
        // Q = F C⁻¹ (3×2), P = Q Fᵀ
        let q: [[f64; 2]; 3] = std::array::from_fn(|b| {
            [
                fm[b][0] * ci.xx + fm[b][1] * ci.xy,
                fm[b][0] * ci.xy + fm[b][1] * ci.yy,
            ]
        });
        let proj: [[f64; 3]; 3] = std::array::from_fn(|b| {
            std::array::from_fn(|a| q[b][0] * fm[a][0] + q[b][1] * fm[a][1])
        });
        let w = r.a0 * fz.j;
        for k in 0..3 {
            let g = r.grad[k];
            let h = [ci.xx * g[0] + ci.xy * g[1], ci.xy * g[0] + ci.yy * g[1]];
            let gh = g[0] * h[0] + g[1] * h[1];
            let v: [f64; 3] = std::array::from_fn(|b| fm[b][0] * h[0] + fm[b][1] * h[1]);
            let blk = &mut out[f[k] as usize];
            for b in 0..3 {
                for a in 0..3 {
                    blk[b][a] += w * (gh * proj[b][a] + v[b] * v[a]);
                }
            }
        }
    }
}

/// The traces of K's diagonal blocks, tr K_kk = Σ_faces∋k A0 J (2 g·h + |v|²) =
/// Σ A0 J · 3 g·C⁻¹g (in [`diagonal_blocks`]' notation: tr P = tr(C⁻¹C) = 2 on the tangent
/// plane, and |v|² = hᵀC h = g·h), for the bounds of the solve's early stop.
#[cfg(test)]
fn diagonal_traces(
    reference: &Reference,
    faces: &[[u32; 3]],
    frozen: &[FrozenFace],
    n: usize,
    out: &mut Vec<f64>,
) {
    out.clear();
    out.resize(n, 0.0);
    for ((f, r), fz) in faces.iter().zip(&reference.faces).zip(frozen) {
        let t = face_traces(fz.ci, fz.j, r);
        for k in 0..3 {
            out[f[k] as usize] += t[k];
        }
    }
}

/// Inverse of a symmetric positive-definite 3×3 matrix (by its adjugate).
fn inverse3(m: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let c = |i: usize, j: usize| {
        let (i1, i2) = ((i + 1) % 3, (i + 2) % 3);
        let (j1, j2) = ((j + 1) % 3, (j + 2) % 3);
        m[i1][j1] * m[i2][j2] - m[i1][j2] * m[i2][j1]
    };
    let det = m[0][0] * c(0, 0) + m[0][1] * c(0, 1) + m[0][2] * c(0, 2);
    std::array::from_fn(|i| std::array::from_fn(|j| c(j, i) / det))
}

fn mul3(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|a| m[a][0] * v[0] + m[a][1] * v[1] + m[a][2] * v[2])
}

fn dot(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| p[0] * q[0] + p[1] * q[1] + p[2] * q[2])
        .sum()
}

/// Scratch vectors of one capsule's solve.
#[derive(Clone, Debug, Default)]
pub struct Scratch {
    frozen: Vec<FrozenFace>,
    frozen_lanes: Vec<FrozenLanes>,
    hinges: Vec<super::hinge_viscosity::FrozenHinge>,
    r: Vec<[f64; 3]>,
    z: Vec<[f64; 3]>,
    p: Vec<[f64; 3]>,
    q: Vec<[f64; 3]>,
    /// Inverse diagonal blocks (M⁻¹ + G K_ii)⁻¹ of the preconditioner.
    pinv: Vec<[[f64; 3]; 3]>,
    /// tr K_ii, for the early stop's bounds.
    trace: Vec<f64>,
    /// The volume gradient at x + u of [`start_pass`], for [`project_volume_slip`].
    pub(super) grad: Vec<[f64; 3]>,
    /// The self-mobilities of the capsule's nodes
    /// ([`super::Capsules::self_mobility_moves`] fills them).
    pub(super) mobility: Vec<f64>,
    /// The start pass's nodal sums, one record per node ([`start_pass`]).
    acc: Vec<Lanes>,
    /// The start pass's per-node inputs ([`start_pass`]).
    inp: Vec<Lanes>,
    last: Vec<f64>,
    /// Every node's mobility three times, the right-hand side component by component and the
    /// early stop's denominators 1/m_i + ⅔ G tr K_ii.
    m3: Vec<f64>,
    b: Vec<f64>,
    den: Vec<f64>,
}

/// Solves (★) for one capsule: `dx` ← the node displacements of the step, from the interpolated
/// velocities `u` (times Δt = 1), this step's viscous forces `phi_v`, the self-mobilities
/// `mobility` (> 0), the Maxwell gain G and relaxation 1 − a. On entry `dx` is the starting
/// guess: `u` is the explicit move, `u` plus the last step's slip the warm start of a run
/// ([`super::Capsules::self_mobility_moves`]), which leaves only the slip's change per step to
/// the iterations. On return `s.grad` holds the volume gradient at x + u for
/// [`project_volume_slip`]. `keep_frozen` says whether the start pass keeps the frozen faces
/// for the full path (a guess that only changes the cost: true where the last solve of the
/// capsule needed the full path; without them the full path freezes the faces again).
#[allow(clippy::too_many_arguments)]
pub fn solve_move(
    reference: &Reference,
    faces: &[[u32; 3]],
    hinge: Option<(&[f64], f64)>,
    x: &[[f64; 3]],
    gain: f64,
    relax: f64,
    mobility: &[f64],
    u: &[[f64; 3]],
    phi_v: &[[f64; 3]],
    dx: &mut [[f64; 3]],
    max_iterations: usize,
    tolerance: f64,
    keep_frozen: bool,
    s: &mut Scratch,
) -> SolveStats {
    let n = x.len();
    // r is written whole below and q by the start pass; z and p only on the full path
    s.r.resize(n, [0.0; 3]);
    s.q.resize(n, [0.0; 3]);
    // b = M⁻¹ u − (1 − a) φ_v ; x0 = dx as given (u plus a guess of the slip δ = x0 − u)
    //   ⇒  r0 = b − A x0 = −(1 − a) φ_v − M⁻¹ δ − G K x0
    // (the freeze, K x0 and the volume gradient of the slip's projection in one pass)
    start_pass(
        reference,
        faces,
        x,
        u,
        dx,
        keep_frozen,
        &mut s.frozen_lanes,
        &mut s.acc,
        &mut s.inp,
        &mut s.last,
        &mut s.trace,
        &mut s.q,
        &mut s.grad,
    );
    let hinges = &reference.hinges;
    if let Some((w, c)) = hinge {
        super::hinge_viscosity::freeze(hinges, w, c, x, &mut s.hinges);
    }
    let with_hinges = hinge.is_some();
    if with_hinges {
        super::hinge_viscosity::tangent_add(hinges, &s.hinges, dx, &mut s.q);
    }
    // component by component over the 3n values, so that the divisions vectorise (each value
    // is the same expression as node by node)
    s.m3.clear();
    s.m3.extend(mobility.iter().flat_map(|&m| [m, m, m]));
    let (phf, uf) = (phi_v.as_flattened(), u.as_flattened());
    {
        let (df, qf, rf) = (
            dx.as_flattened(),
            s.q.as_flattened(),
            s.r.as_flattened_mut(),
        );
        for (j, r) in rf.iter_mut().enumerate() {
            *r = -relax * phf[j] - (df[j] - uf[j]) / s.m3[j] - gain * qf[j];
        }
    }
    let rhs = |i: usize| -> [f64; 3] {
        std::array::from_fn(|a| u[i][a] / mobility[i] - relax * phi_v[i][a])
    };
    // Most steps the warm start already meets the tolerance (docs/validation.md §7, the
    // cost). That is decided here without the preconditioner where bounds allow: with
    // P_i = I/m_i + G K_ii and K_ii positive semi-definite, P_i⁻¹ ≤ m_i I and
    // P_i⁻¹ ≥ I/(1/m_i + G λ_max(K_ii)), with λ_max(K_ii) ≤ ⅔ tr K_ii (each face's block
    // A0 J ((g·h) P + v vᵀ) has the eigenvalues 2 g·h, g·h and 0, as |v|² = g·h and v lies
    // in the tangent plane; the largest eigenvalue of a sum is at most the sum of the
    // largest), so r·P⁻¹r ≤ Σ m_i |r_i|² and b·P⁻¹b ≥ Σ |b_i|²/(1/m_i + ⅔ G tr K_ii). Where
    // those bounds meet the stop with [`EARLY_STOP_MARGIN`], the exact test below would have
    // stopped before the first iteration too, so the move is bitwise the one of the full
    // path.
    if !with_hinges && gain >= 0.0 && max_iterations > 0 {
        let (mut r_up, mut b_low) = (0.0, 0.0);
        let g_max = gain * (2.0 / 3.0);
        // the right-hand side and the bounds' denominators first, in loops that vectorise
        s.b.clear();
        s.b.extend(
            uf.iter()
                .zip(phf)
                .zip(&s.m3)
                .map(|((u, p), m)| u / m - relax * p),
        );
        s.den.clear();
        s.den.extend(
            mobility
                .iter()
                .zip(&s.trace)
                .map(|(m, t)| 1.0 / m + g_max * t),
        );
        for i in 0..n {
            let (r, b) = (s.r[i], &s.b[3 * i..3 * i + 3]);
            r_up += mobility[i] * (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]);
            b_low += (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]) / s.den[i];
        }
        if r_up <= EARLY_STOP_MARGIN * tolerance * tolerance * b_low {
            return SolveStats {
                iterations: 0,
                residual: if b_low > 0.0 {
                    (r_up / b_low).sqrt()
                } else {
                    0.0
                },
                early_stop: true,
            };
        }
    }
    s.z.resize(n, [0.0; 3]);
    s.p.resize(n, [0.0; 3]);
    // block-Jacobi preconditioner P_i = I/m_i + G K_ii
    s.pinv.clear();
    s.pinv.resize(n, [[0.0; 3]; 3]);
    if s.frozen_lanes.len() != faces.len().div_ceil(LANES) {
        // the start pass did not keep them (`keep_frozen`)
        freeze_lanes_direct(reference, faces, x, &mut s.frozen_lanes);
    }
    unfreeze_lanes(&s.frozen_lanes, faces.len(), &mut s.frozen);
    diagonal_blocks(reference, faces, &s.frozen, &mut s.pinv);
    if with_hinges {
        super::hinge_viscosity::diagonal_add(hinges, &s.hinges, &mut s.pinv);
    }
    for (b, m) in s.pinv.iter_mut().zip(mobility) {
        let mut p: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| gain * b[i][j]));
        for (a, row) in p.iter_mut().enumerate() {
            row[a] += 1.0 / m;
        }
        *b = inverse3(p);
    }
    let mut bnorm = 0.0;
    for i in 0..n {
        let b = rhs(i);
        let pb = mul3(&s.pinv[i], b);
        bnorm += b[0] * pb[0] + b[1] * pb[1] + b[2] * pb[2];
        s.z[i] = mul3(&s.pinv[i], s.r[i]);
    }
    s.p.copy_from_slice(&s.z);
    let mut rz = dot(&s.r, &s.z);
    let target = tolerance * tolerance * bnorm;
    let mut it = 0;
    while rz > target && it < max_iterations {
        tangent_apply_lanes(reference, faces, &s.frozen_lanes, &s.p, &mut s.q);
        if with_hinges {
            super::hinge_viscosity::tangent_add(hinges, &s.hinges, &s.p, &mut s.q);
        }
        for i in 0..n {
            for a in 0..3 {
                s.q[i][a] = s.p[i][a] / mobility[i] + gain * s.q[i][a];
            }
        }
        let alpha = rz / dot(&s.p, &s.q);
        for i in 0..n {
            for a in 0..3 {
                dx[i][a] += alpha * s.p[i][a];
                s.r[i][a] -= alpha * s.q[i][a];
            }
            s.z[i] = mul3(&s.pinv[i], s.r[i]);
        }
        let rz_new = dot(&s.r, &s.z);
        let beta = rz_new / rz;
        rz = rz_new;
        for i in 0..n {
            for a in 0..3 {
                s.p[i][a] = s.z[i][a] + beta * s.p[i][a];
            }
        }
        it += 1;
    }
    SolveStats {
        iterations: it,
        residual: if bnorm > 0.0 {
            (rz / bnorm).sqrt()
        } else {
            0.0
        },
        early_stop: false,
    }
}

/// [`project_volume_slip`] with its own volume gradient at x + u Δt (`grad` and `moved` are
/// scratch): the reference that the solve's [`start_pass`] gradient is checked against.
#[cfg(test)]
fn remove_volume_slip(
    faces: &[[u32; 3]],
    x: &[[f64; 3]],
    u: &[[f64; 3]],
    dx: &mut [[f64; 3]],
    grad: &mut Vec<[f64; 3]>,
    moved: &mut Vec<[f64; 3]>,
) {
    moved.clear();
    moved.extend(
        x.iter()
            .zip(u)
            .map(|(p, v)| [p[0] + v[0], p[1] + v[1], p[2] + v[2]]),
    );
    grad.clear();
    grad.resize(x.len(), [0.0; 3]);
    super::volume::add_volume_gradient(1.0, moved, faces, moved[0], grad);
    project_volume_slip(grad, u, dx);
}

/// Removes from the move's slip δ_i = Δx_i − u_i Δt its part along the volume gradient
/// g_i = ∂V/∂x_i at the explicitly moved nodes x + u Δt, given in `grad` (the solve's
/// [`start_pass`] leaves it in its scratch): δ ← δ − (Σ g·δ / Σ g·g) g, so that the slip
/// changes the enclosed volume of the explicit move by nothing to first order in δ (the
/// interpolated velocity of the incompressible fluid keeps it to the interpolation's
/// accuracy). Without it the slip of squeezed capsules in dense suspensions drifts their volume
/// (docs/validation.md §6).
pub fn project_volume_slip(grad: &[[f64; 3]], u: &[[f64; 3]], dx: &mut [[f64; 3]]) {
    let (mut num, mut den) = (0.0, 0.0);
    for ((g, d), v) in grad.iter().zip(dx.iter()).zip(u) {
        for a in 0..3 {
            num += g[a] * (d[a] - v[a]);
            den += g[a] * g[a];
        }
    }
    if den > 0.0 {
        let k = num / den;
        for (d, g) in dx.iter_mut().zip(grad.iter()) {
            for a in 0..3 {
                d[a] -= k * g[a];
            }
        }
    }
}

/// Corrects the displacements `dx` of one capsule so that the volume at x + Δx is `v0` to
/// second order: one Newton step along the volume gradient g at the moved nodes,
/// Δx ← Δx − ((V(x + Δx) − v0)/Σ g·g) g. The membrane is impermeable, but the interpolated
/// velocity of the immersed boundary is not exactly divergence-free at a membrane that
/// carries a pressure jump, so squeezed capsules leak volume at a steady rate that the
/// penalty k_V only slows (in dense suspensions about 0.3 % per unit strain at the default
/// k_V, docs/validation.md §6). The correction is normal to the membrane and as small as the
/// leak of one step plus the error left by the last one; `ibm.volume_constraint` turns it on.
/// `grad` and `moved` are scratch. Returns the relative volume error it removed.
pub fn constrain_volume(
    faces: &[[u32; 3]],
    x: &[[f64; 3]],
    v0: f64,
    dx: &mut [[f64; 3]],
    grad: &mut Vec<[f64; 3]>,
    moved: &mut Vec<[f64; 3]>,
) -> f64 {
    moved.clear();
    moved.extend(
        x.iter()
            .zip(dx.iter())
            .map(|(p, d)| [p[0] + d[0], p[1] + d[1], p[2] + d[2]]),
    );
    let o = moved[0];
    let v = super::volume::volume_about(moved, faces, o);
    grad.clear();
    grad.resize(x.len(), [0.0; 3]);
    super::volume::add_volume_gradient(1.0, moved, faces, o, grad);
    let den: f64 = grad.iter().flatten().map(|g| g * g).sum();
    if den > 0.0 {
        let k = (v - v0) / den;
        for (d, g) in dx.iter_mut().zip(grad.iter()) {
            for a in 0..3 {
                d[a] -= k * g[a];
            }
        }
    }
    (v - v0) / v0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::membrane::capsules::{capsule_forces, MembraneParams, Model};
    use crate::membrane::maxwell_viscosity::{to_lanes, MaxwellState};
    use crate::membrane::Mesh;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// An icosphere sheared and stretched by a smooth field plus node noise, and its reference.
    fn deformed(seed: u64) -> (Mesh, Reference, Vec<[f64; 3]>) {
        let mesh = Mesh::icosphere(3, 4.0, [0.0; 3]).unwrap();
        let reference = Reference::new(&mesh.vertices, &mesh.faces);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let x = mesh
            .vertices
            .iter()
            .map(|p| {
                let mut q = [1.2 * p[0] + 0.3 * p[2], 0.9 * p[1], 1.05 * p[2]];
                q.iter_mut()
                    .for_each(|v| *v += 0.05 * (rng.random::<f64>() - 0.5));
                q
            })
            .collect();
        (mesh, reference, x)
    }

    fn random_field(n: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| std::array::from_fn(|_| rng.random::<f64>() - 0.5))
            .collect()
    }

    /// K w is minus the derivative of the Kelvin–Voigt viscous forces (one Maxwell step with
    /// t_M = 0 from C_prev = C(x)) along w: a central difference at ε = 10⁻⁵ agrees to 10⁻⁷
    /// relative (the difference is O(ε²); the tolerance leaves room for round-off).
    #[test]
    fn self_mobility_tangent_is_the_derivative_of_the_viscous_forces() {
        let (mesh, reference, x) = deformed(1);
        let n = x.len();
        let mu_m = 1.7;
        let mut p = MembraneParams::skalak(1e-3, 1e-3);
        p.mu_m = mu_m;
        p.e_m = None;
        p.k_v = 0.0;
        let model = Model::new(&p);
        let w = random_field(n, 2);
        let rest: Vec<MaxwellState> = {
            let mut fz = Vec::new();
            freeze(&reference, &mesh.faces, &x, &mut fz);
            fz.iter()
                .map(|f| MaxwellState::at_rest(crate::membrane::law::cauchy_green(&f.f)))
                .collect()
        };
        let viscous_at = |eps: f64| {
            let y: Vec<[f64; 3]> = x
                .iter()
                .zip(&w)
                .map(|(p, d)| std::array::from_fn(|a| p[a] + eps * d[a]))
                .collect();
            let mut states = to_lanes(&rest);
            let (mut e, mut v) = (vec![[0.0; 3]; n], vec![[0.0; 3]; n]);
            capsule_forces(
                &model,
                &reference,
                &mesh.faces,
                &y,
                &mut states,
                1.0,
                &mut e,
                &mut v,
            );
            v
        };
        let eps = 1e-5;
        let (vp, vm) = (viscous_at(eps), viscous_at(-eps));
        let mut fz = Vec::new();
        freeze(&reference, &mesh.faces, &x, &mut fz);
        let mut kw = vec![[0.0; 3]; n];
        tangent_apply(&reference, &mesh.faces, &fz, &w, &mut kw);
        let scale = kw.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        let mut err = 0.0f64;
        for i in 0..n {
            for a in 0..3 {
                let fd = -(vp[i][a] - vm[i][a]) / (2.0 * eps) / mu_m;
                err = err.max((fd - kw[i][a]).abs());
            }
        }
        assert!(scale > 1e-2, "{scale}");
        assert!(
            err < 1e-7 * scale,
            "max error {err} against max |Kw| {scale}"
        );
    }

    /// The lane product is bitwise the face-by-face one (180 faces: 22 full blocks and a
    /// partial one).
    #[test]
    fn self_mobility_tangent_lanes_are_bitwise_the_scalar_product() {
        let (mesh, reference, x) = deformed(3);
        let n = x.len();
        assert_ne!(mesh.faces.len() % LANES, 0);
        let (mut fz, mut fl) = (Vec::new(), Vec::new());
        freeze(&reference, &mesh.faces, &x, &mut fz);
        freeze_lanes(&fz, &mut fl);
        for seed in 20..23 {
            let w = random_field(n, seed);
            let (mut a, mut b) = (vec![[0.0; 3]; n], vec![[1.0; 3]; n]);
            tangent_apply(&reference, &mesh.faces, &fz, &w, &mut a);
            tangent_apply_lanes(&reference, &mesh.faces, &fl, &w, &mut b);
            assert!(a.iter().flatten().any(|v| *v != 0.0));
            assert_eq!(a, b);
        }
    }

    /// The traces of the early stop are those of the diagonal blocks, to round-off, and ⅔ of
    /// each is an upper bound on its block's largest eigenvalue.
    #[test]
    fn self_mobility_diagonal_traces_are_the_blocks_traces() {
        let (mesh, reference, x) = deformed(11);
        let n = x.len();
        let mut fz = Vec::new();
        freeze(&reference, &mesh.faces, &x, &mut fz);
        let mut blocks = vec![[[0.0; 3]; 3]; n];
        diagonal_blocks(&reference, &mesh.faces, &fz, &mut blocks);
        let mut traces = Vec::new();
        diagonal_traces(&reference, &mesh.faces, &fz, n, &mut traces);
        for (b, t) in blocks.iter().zip(&traces) {
            let exact = b[0][0] + b[1][1] + b[2][2];
            assert!(exact > 0.0);
            assert!((t - exact).abs() < 1e-12 * exact, "{t} against {exact}");
            // the early stop's bound on the largest eigenvalue
            let m = nalgebra::Matrix3::from_fn(|i, j| b[i][j]);
            let lmax = m.symmetric_eigenvalues().max();
            assert!(
                lmax > 0.0 && lmax <= (2.0 / 3.0) * t * (1.0 + 1e-12),
                "{lmax} against ⅔ {t}"
            );
        }
    }

    /// The solve's one-pass lane freeze is bitwise the scalar freeze put into lanes, its
    /// traces bitwise the scalar traces, and the faces read back from the lanes bitwise the
    /// scalar faces (a face count that is not a multiple of the lanes, so that the padding of
    /// the last block is exercised too).
    #[test]
    fn self_mobility_lane_freeze_is_bitwise_the_scalar_one() {
        let (mesh, reference, x) = deformed(7);
        let n = x.len();
        assert_ne!(mesh.faces.len() % LANES, 0);
        let (mut fz, mut fl) = (Vec::new(), Vec::new());
        freeze(&reference, &mesh.faces, &x, &mut fz);
        freeze_lanes(&fz, &mut fl);
        let (mut direct, mut traces) = (Vec::new(), Vec::new());
        freeze_lanes_with_traces(&reference, &mesh.faces, &x, &mut direct, &mut traces);
        assert_eq!(fl.len(), direct.len());
        for (a, b) in fl.iter().zip(&direct) {
            assert_eq!(a.f, b.f);
            assert_eq!((a.ci.xx, a.ci.xy, a.ci.yy), (b.ci.xx, b.ci.xy, b.ci.yy));
            assert_eq!(a.j, b.j);
        }
        let mut scalar_traces = Vec::new();
        diagonal_traces(&reference, &mesh.faces, &fz, n, &mut scalar_traces);
        assert_eq!(traces, scalar_traces);
        let mut back = Vec::new();
        unfreeze_lanes(&direct, mesh.faces.len(), &mut back);
        assert_eq!(back.len(), fz.len());
        for (a, b) in back.iter().zip(&fz) {
            assert_eq!(a.f, b.f);
            assert_eq!((a.ci.xx, a.ci.xy, a.ci.yy), (b.ci.xx, b.ci.xy, b.ci.yy));
            assert_eq!(a.j, b.j);
        }
    }

    /// The solve's one-pass start is bitwise its three passes: the lane freeze and traces,
    /// the lane product K w and the volume gradient at x + u (a face count that is not a
    /// multiple of the lanes).
    #[test]
    fn self_mobility_start_pass_is_bitwise_its_three_passes() {
        let (mesh, reference, x) = deformed(5);
        let n = x.len();
        assert_ne!(mesh.faces.len() % LANES, 0);
        let (u, w) = (random_field(n, 30), random_field(n, 31));
        let (mut fl, mut traces) = (Vec::new(), Vec::new());
        freeze_lanes_with_traces(&reference, &mesh.faces, &x, &mut fl, &mut traces);
        let mut kw = vec![[0.0; 3]; n];
        tangent_apply_lanes(&reference, &mesh.faces, &fl, &w, &mut kw);
        let moved: Vec<[f64; 3]> = x
            .iter()
            .zip(&u)
            .map(|(p, v)| [p[0] + v[0], p[1] + v[1], p[2] + v[2]])
            .collect();
        let mut grad = vec![[0.0; 3]; n];
        crate::membrane::volume::add_volume_gradient(1.0, &moved, &mesh.faces, moved[0], &mut grad);
        let (mut fl2, mut traces2, mut grad2) = (Vec::new(), Vec::new(), Vec::new());
        let mut kw2 = vec![[1.0; 3]; n];
        start_pass(
            &reference,
            &mesh.faces,
            &x,
            &u,
            &w,
            true,
            &mut fl2,
            &mut Vec::new(),
            &mut Vec::new(),
            &mut Vec::new(),
            &mut traces2,
            &mut kw2,
            &mut grad2,
        );
        assert_eq!(fl.len(), fl2.len());
        for (a, b) in fl.iter().zip(&fl2) {
            assert_eq!(a.f, b.f);
            assert_eq!((a.ci.xx, a.ci.xy, a.ci.yy), (b.ci.xx, b.ci.xy, b.ci.yy));
            assert_eq!(a.j, b.j);
        }
        assert_eq!(traces, traces2);
        assert!(kw.iter().flatten().any(|v| *v != 0.0));
        assert_eq!(kw, kw2);
        assert!(grad.iter().flatten().any(|v| *v != 0.0));
        assert_eq!(grad, grad2);
    }

    /// Whether the start pass keeps the frozen faces changes only the cost: on the full path
    /// (a far start, so that the solve iterates) the move is bitwise the same either way.
    #[test]
    fn self_mobility_solve_is_bitwise_the_same_with_and_without_kept_faces() {
        let (mesh, reference, x) = deformed(13);
        let n = x.len();
        let mobility: Vec<f64> = (0..n).map(|i| 0.25 + 0.05 * (i % 7) as f64).collect();
        let (u, phi) = (random_field(n, 14), random_field(n, 15));
        let solve = |keep: bool| {
            let mut s = Scratch::default();
            let mut dx: Vec<[f64; 3]> = u.iter().map(|v| [0.5 * v[0], v[1], -v[2]]).collect();
            let st = solve_move(
                &reference,
                &mesh.faces,
                None,
                &x,
                0.4,
                0.03,
                &mobility,
                &u,
                &phi,
                &mut dx,
                100,
                1e-9,
                keep,
                &mut s,
            );
            (dx, st)
        };
        let (a, sa) = solve(true);
        let (b, sb) = solve(false);
        assert!(!sa.early_stop && sa.iterations > 2, "{sa:?}");
        assert_eq!(sa, sb);
        assert_eq!(a, b);
    }

    /// The early stop never stops a solve that the preconditioned test would go on with: from
    /// warm starts at a range of distances from the solution, whenever the solve returns
    /// without an iteration, the exact relative residual in the preconditioner's norm is
    /// within the tolerance, and the move is the start unchanged. The near starts take the
    /// early stop, the far ones iterate.
    #[test]
    fn self_mobility_early_stop_implies_the_preconditioned_stop() {
        let (mesh, reference, x) = deformed(7);
        let n = x.len();
        let mobility: Vec<f64> = (0..n)
            .map(|i| 0.2 + 0.6 * ((i * 7) % 11) as f64 / 10.0)
            .collect();
        let (u, phi) = (random_field(n, 8), random_field(n, 9));
        let (gain, relax, tol) = (0.3, 0.02, 1e-4);
        let mut s = Scratch::default();
        let solve = |dx: &mut Vec<[f64; 3]>, tol: f64, s: &mut Scratch| {
            solve_move(
                &reference,
                &mesh.faces,
                None,
                &x,
                gain,
                relax,
                &mobility,
                &u,
                &phi,
                dx,
                MAX_ITERATIONS,
                tol,
                true,
                s,
            )
        };
        let mut exact = u.clone();
        solve(&mut exact, 1e-13, &mut s);
        // the preconditioned relative residual of a start, computed here independently
        let mut fz = Vec::new();
        freeze(&reference, &mesh.faces, &x, &mut fz);
        let mut blocks = vec![[[0.0; 3]; 3]; n];
        diagonal_blocks(&reference, &mesh.faces, &fz, &mut blocks);
        let pinv: Vec<[[f64; 3]; 3]> = blocks
            .iter()
            .zip(&mobility)
            .map(|(b, m)| {
                inverse3(std::array::from_fn(|i| {
                    std::array::from_fn(|j| gain * b[i][j] + if i == j { 1.0 / m } else { 0.0 })
                }))
            })
            .collect();
        let precond_residual = |start: &[[f64; 3]]| {
            let mut k = vec![[0.0; 3]; n];
            tangent_apply(&reference, &mesh.faces, &fz, start, &mut k);
            let (mut rz, mut bb) = (0.0, 0.0);
            for i in 0..n {
                let b: [f64; 3] =
                    std::array::from_fn(|a| u[i][a] / mobility[i] - relax * phi[i][a]);
                let r: [f64; 3] =
                    std::array::from_fn(|a| b[a] - start[i][a] / mobility[i] - gain * k[i][a]);
                let (pr, pb) = (mul3(&pinv[i], r), mul3(&pinv[i], b));
                rz += r[0] * pr[0] + r[1] * pr[1] + r[2] * pr[2];
                bb += b[0] * pb[0] + b[1] * pb[1] + b[2] * pb[2];
            }
            (rz / bb).sqrt()
        };
        let (mut early, mut iterated) = (0, 0);
        for (k, scale) in [1e-9, 1e-7, 1e-6, 1e-5, 3e-5, 1e-4, 1e-3, 1e-2]
            .into_iter()
            .enumerate()
        {
            let noise = random_field(n, 30 + k as u64);
            let start: Vec<[f64; 3]> = exact
                .iter()
                .zip(&noise)
                .map(|(e, w)| std::array::from_fn(|a| e[a] + scale * w[a]))
                .collect();
            let mut dx = start.clone();
            let st = solve(&mut dx, tol, &mut s);
            if st.iterations == 0 {
                early += 1;
                assert_eq!(dx, start, "a solve without iterations moved the start");
                let rel = precond_residual(&start);
                assert!(
                    rel <= tol,
                    "stopped early at residual {rel} (scale {scale})"
                );
                assert!(st.residual >= rel, "{} is no bound of {rel}", st.residual);
            } else {
                iterated += 1;
            }
        }
        assert!(
            early >= 2 && iterated >= 2,
            "early {early}, iterated {iterated}"
        );
    }

    /// K is symmetric and positive semi-definite, and rigid motions (translations,
    /// infinitesimal rotations) are in its null space.
    #[test]
    fn self_mobility_tangent_is_symmetric_psd_with_rigid_null_space() {
        let (mesh, reference, x) = deformed(3);
        let n = x.len();
        let mut fz = Vec::new();
        freeze(&reference, &mesh.faces, &x, &mut fz);
        let apply = |w: &[[f64; 3]]| {
            let mut o = vec![[0.0; 3]; n];
            tangent_apply(&reference, &mesh.faces, &fz, w, &mut o);
            o
        };
        let (u, w) = (random_field(n, 4), random_field(n, 5));
        let (uk, wk) = (dot(&u, &apply(&w)), dot(&w, &apply(&u)));
        assert!((uk - wk).abs() < 1e-12 * uk.abs().max(1.0), "{uk} vs {wk}");
        for s in 6..16 {
            let v = random_field(n, s);
            assert!(dot(&v, &apply(&v)) > 0.0);
        }
        let norm = dot(&w, &apply(&w)).sqrt();
        let translation = vec![[0.3, -0.2, 0.7]; n];
        let rotation: Vec<[f64; 3]> = x
            .iter()
            .map(|p| {
                let om = [0.2, -0.5, 0.4];
                [
                    om[1] * p[2] - om[2] * p[1],
                    om[2] * p[0] - om[0] * p[2],
                    om[0] * p[1] - om[1] * p[0],
                ]
            })
            .collect();
        for rigid in [translation, rotation] {
            let k = apply(&rigid);
            let m = k.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(m < 1e-12 * norm.max(1.0), "rigid motion gives |K w| = {m}");
        }
    }

    /// The preconditioner's blocks are K's diagonal blocks: e_{i,a}ᵀ K e_{i,b} from the
    /// matrix-free product, to round-off.
    #[test]
    fn self_mobility_diagonal_blocks_match_the_tangent() {
        let (mesh, reference, x) = deformed(11);
        let n = x.len();
        let mut fz = Vec::new();
        freeze(&reference, &mesh.faces, &x, &mut fz);
        let mut blocks = vec![[[0.0; 3]; 3]; n];
        diagonal_blocks(&reference, &mesh.faces, &fz, &mut blocks);
        let mut out = vec![[0.0; 3]; n];
        let mut worst = 0.0f64;
        let mut largest = 0.0f64;
        for i in (0..n).step_by(7) {
            for b in 0..3 {
                let mut e = vec![[0.0; 3]; n];
                e[i][b] = 1.0;
                tangent_apply(&reference, &mesh.faces, &fz, &e, &mut out);
                for a in 0..3 {
                    worst = worst.max((out[i][a] - blocks[i][a][b]).abs());
                    largest = largest.max(out[i][a].abs());
                }
            }
        }
        assert!(largest > 1e-2, "{largest}");
        assert!(worst < 1e-12 * largest, "{worst} against {largest}");
        let m = [[2.0, 0.3, -0.1], [0.3, 1.5, 0.2], [-0.1, 0.2, 3.0]];
        let inv = inverse3(m);
        for (a, row) in m.iter().enumerate() {
            for c in 0..3 {
                let v: f64 = (0..3).map(|k| row[k] * inv[k][c]).sum();
                assert!((v - f64::from(u8::from(a == c))).abs() < 1e-14);
            }
        }
    }

    /// With the bending viscosity the solve satisfies (M⁻¹ + G (K + K_h)) Δx = M⁻¹ u − (1 − a) φ
    /// to its tolerance (K_h the hinges' tangent, [`super::super::hinge_viscosity`]).
    #[test]
    fn self_mobility_solve_with_hinges_satisfies_the_implicit_move() {
        use crate::membrane::hinge_viscosity as hv;
        let (mesh, reference, x) = deformed(11);
        let n = x.len();
        let mobility: Vec<f64> = (0..n)
            .map(|i| 0.2 + 0.6 * ((i * 5) % 13) as f64 / 12.0)
            .collect();
        let (u, phi) = (random_field(n, 12), random_field(n, 13));
        let (gain, relax, c) = (0.3, 0.02, 0.7);
        let w = hv::unit_weights(&mesh.vertices, &reference.hinges);
        let mut dx = u.clone();
        let mut s = Scratch::default();
        let st = solve_move(
            &reference,
            &mesh.faces,
            Some((&w, c)),
            &x,
            gain,
            relax,
            &mobility,
            &u,
            &phi,
            &mut dx,
            MAX_ITERATIONS,
            1e-10,
            true,
            &mut s,
        );
        assert!(st.iterations > 0 && st.iterations < 100, "{st:?}");
        let mut fz = Vec::new();
        freeze(&reference, &mesh.faces, &x, &mut fz);
        let mut kdx = vec![[0.0; 3]; n];
        tangent_apply(&reference, &mesh.faces, &fz, &dx, &mut kdx);
        let mut fh = Vec::new();
        hv::freeze(&reference.hinges, &w, c, &x, &mut fh);
        let mut khdx = vec![[0.0; 3]; n];
        hv::tangent_add(&reference.hinges, &fh, &dx, &mut khdx);
        let hinge_part: f64 = khdx.iter().flatten().map(|v| v.abs()).sum();
        assert!(hinge_part > 0.0);
        let mut worst = 0.0f64;
        for i in 0..n {
            for a in 0..3 {
                let lhs = dx[i][a] + mobility[i] * gain * (kdx[i][a] + khdx[i][a]);
                let rhs = u[i][a] - mobility[i] * relax * phi[i][a];
                worst = worst.max((lhs - rhs).abs());
            }
        }
        assert!(worst < 1e-8, "residual {worst}");
    }

    /// The solve satisfies (★) to its tolerance, leaves a rigid motion without viscous force
    /// unchanged, and with zero gain and force returns the explicit move.
    #[test]
    fn self_mobility_solve_satisfies_the_implicit_move() {
        let (mesh, reference, x) = deformed(7);
        let n = x.len();
        let mobility: Vec<f64> = (0..n)
            .map(|i| 0.2 + 0.6 * ((i * 7) % 11) as f64 / 10.0)
            .collect();
        let (u, phi) = (random_field(n, 8), random_field(n, 9));
        let (gain, relax) = (0.3, 0.02);
        let mut dx = u.clone();
        let mut s = Scratch::default();
        let st = solve_move(
            &reference,
            &mesh.faces,
            None,
            &x,
            gain,
            relax,
            &mobility,
            &u,
            &phi,
            &mut dx,
            MAX_ITERATIONS,
            1e-10,
            true,
            &mut s,
        );
        assert!(st.iterations > 0 && st.iterations < 60, "{st:?}");
        let mut fz = Vec::new();
        freeze(&reference, &mesh.faces, &x, &mut fz);
        let mut kdx = vec![[0.0; 3]; n];
        tangent_apply(&reference, &mesh.faces, &fz, &dx, &mut kdx);
        let mut worst = 0.0f64;
        for i in 0..n {
            for a in 0..3 {
                let lhs = dx[i][a] + mobility[i] * gain * kdx[i][a];
                let rhs = u[i][a] - mobility[i] * relax * phi[i][a];
                worst = worst.max((lhs - rhs).abs());
            }
        }
        assert!(worst < 1e-8, "residual {worst}");
        // a rigid translation and no viscous force: the move is the translation
        let t = vec![[0.1, 0.2, -0.3]; n];
        let zero = vec![[0.0; 3]; n];
        solve_move(
            &reference,
            &mesh.faces,
            None,
            &x,
            gain,
            relax,
            &mobility,
            &t,
            &zero,
            {
                dx.copy_from_slice(&t);
                &mut dx
            },
            MAX_ITERATIONS,
            1e-10,
            true,
            &mut s,
        );
        assert!(dx
            .iter()
            .zip(&t)
            .all(|(a, b)| (0..3).all(|k| (a[k] - b[k]).abs() < 1e-14)));
        solve_move(
            &reference,
            &mesh.faces,
            None,
            &x,
            0.0,
            0.0,
            &mobility,
            &u,
            &zero,
            {
                dx.copy_from_slice(&u);
                &mut dx
            },
            MAX_ITERATIONS,
            1e-10,
            true,
            &mut s,
        );
        assert_eq!(dx, u);
    }

    /// The warm start: from the converged move itself the solve stops at once and returns it;
    /// from the explicit start and from a wrong guess it reaches the same move to the
    /// tolerance's accuracy.
    #[test]
    fn self_mobility_warm_start_reaches_the_same_move() {
        let (mesh, reference, x) = deformed(5);
        let n = x.len();
        let mobility = vec![0.4; n];
        let (u, phi) = (random_field(n, 3), random_field(n, 4));
        let mut s = Scratch::default();
        let mut solve = |start: Vec<[f64; 3]>| {
            let mut dx = start;
            let st = solve_move(
                &reference,
                &mesh.faces,
                None,
                &x,
                0.3,
                0.02,
                &mobility,
                &u,
                &phi,
                &mut dx,
                MAX_ITERATIONS,
                1e-10,
                true,
                &mut s,
            );
            (dx, st.iterations)
        };
        let (cold, it_cold) = solve(u.clone());
        let (again, it_again) = solve(cold.clone());
        assert!(it_cold > 3, "{it_cold}");
        assert_eq!(it_again, 0);
        assert_eq!(again, cold);
        let wrong: Vec<[f64; 3]> = cold
            .iter()
            .zip(random_field(n, 6))
            .map(|(c, e)| std::array::from_fn(|a| c[a] + 0.1 * e[a]))
            .collect();
        let (warm, _) = solve(wrong);
        let d = warm
            .iter()
            .zip(&cold)
            .flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs()))
            .fold(0.0f64, f64::max);
        assert!(d < 1e-8, "{d}");
    }

    /// [`constrain_volume`] is one Newton step on the volume: a move that changes the volume
    /// by ε (1 % and 0.1 %) is brought back to the reference volume up to a remainder of
    /// order ε² (measured 0.32 ε²; bound 0.5 ε²), and a move that keeps the volume (a rigid
    /// translation) is left alone.
    #[test]
    fn the_volume_constraint_restores_the_volume() {
        let (mesh, _, x) = deformed(3);
        let n = x.len();
        let (mut grad, mut moved) = (Vec::new(), Vec::new());
        let v_of = |dx: &[[f64; 3]]| {
            let y: Vec<[f64; 3]> = x
                .iter()
                .zip(dx)
                .map(|(p, d)| std::array::from_fn(|a| p[a] + d[a]))
                .collect();
            crate::membrane::volume::volume_about(&y, &mesh.faces, y[0])
        };
        let v0 = v_of(&vec![[0.0; 3]; n]);
        let c = x.iter().fold([0.0; 3], |s, p| {
            std::array::from_fn(|a| s[a] + p[a] / n as f64)
        });
        let noise = random_field(n, 12);
        for per_axis in [300.0, 3000.0] {
            // a smooth expansion (ε ≈ 3/per_axis in volume) plus node noise
            let mut dx: Vec<[f64; 3]> = x
                .iter()
                .zip(&noise)
                .map(|(p, e)| {
                    std::array::from_fn(|a| (p[a] - c[a]) / per_axis + 0.3 * e[a] / per_axis)
                })
                .collect();
            let before = (v_of(&dx) - v0) / v0;
            let removed = constrain_volume(&mesh.faces, &x, v0, &mut dx, &mut grad, &mut moved);
            let after = (v_of(&dx) - v0) / v0;
            assert!(before > 2.0 / per_axis && (removed - before).abs() < 1e-15);
            assert!(
                after.abs() < 0.5 * before * before,
                "volume error {after} after the correction of {before}"
            );
        }
        let t = vec![[0.3, -0.2, 0.1]; n];
        let mut dt = t.clone();
        constrain_volume(&mesh.faces, &x, v0, &mut dt, &mut grad, &mut moved);
        let moved_by = dt
            .iter()
            .zip(&t)
            .flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs()))
            .fold(0.0f64, f64::max);
        assert!(moved_by < 1e-12, "{moved_by}");
    }

    /// After [`remove_volume_slip`] a random slip changes the volume only at second order:
    /// V(x + u + δ) − V(x + u) falls like ε² with the slip's size ε (from 10⁻² to 10⁻³ by
    /// ≥ 90×; unprojected it falls like ε), and a slip already tangential is kept.
    #[test]
    fn the_projected_slip_keeps_the_volume() {
        let (mesh, _, x) = deformed(5);
        let o = x[0];
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let u: Vec<[f64; 3]> = (0..x.len())
            .map(|_| std::array::from_fn(|_| 0.01 * (rng.random::<f64>() - 0.5)))
            .collect();
        let noise: Vec<[f64; 3]> = (0..x.len())
            .map(|_| std::array::from_fn(|_| rng.random::<f64>() - 0.5))
            .collect();
        let base: Vec<[f64; 3]> = x
            .iter()
            .zip(&u)
            .map(|(p, v)| std::array::from_fn(|a| p[a] + v[a]))
            .collect();
        let v0 = crate::membrane::volume::volume_about(&base, &mesh.faces, o);
        let (mut grad, mut scratch) = (Vec::new(), Vec::new());
        let mut change = |eps: f64, project: bool, grad: &mut Vec<[f64; 3]>| {
            let mut dx: Vec<[f64; 3]> = u
                .iter()
                .zip(&noise)
                .map(|(v, n)| std::array::from_fn(|a| v[a] + eps * n[a]))
                .collect();
            if project {
                remove_volume_slip(&mesh.faces, &x, &u, &mut dx, grad, &mut scratch);
            }
            let moved: Vec<[f64; 3]> = x
                .iter()
                .zip(&dx)
                .map(|(p, d)| std::array::from_fn(|a| p[a] + d[a]))
                .collect();
            (crate::membrane::volume::volume_about(&moved, &mesh.faces, o) - v0).abs()
        };
        let (p1, p2) = (change(1e-2, true, &mut grad), change(1e-3, true, &mut grad));
        let (r1, r2) = (
            change(1e-2, false, &mut grad),
            change(1e-3, false, &mut grad),
        );
        assert!(p1 / p2 > 90.0, "projected: {p1:e} {p2:e}");
        assert!(
            r1 / r2 < 11.0 && p1 < 0.1 * r1,
            "raw: {r1:e} {r2:e}, projected {p1:e}"
        );
        // A slip orthogonal to the volume gradient is left as it is.
        let (mut g, mut m) = (Vec::new(), Vec::new());
        let mut dx = u.clone();
        remove_volume_slip(&mesh.faces, &x, &u, &mut dx, &mut g, &mut m);
        assert_eq!(dx, u);
    }

    /// The two-point kernel's self-weight: 1 on a lattice node, 1/8 at a cell centre.
    #[test]
    fn self_mobility_weight_of_the_two_point_kernel() {
        use crate::ibm::KernelKind;
        let k = KernelKind::TwoPoint;
        assert!((k.self_weight([3.0, 4.0, 5.0]) - 1.0).abs() < 1e-15);
        assert!((k.self_weight([3.5, 4.5, 5.5]) - 0.125).abs() < 1e-15);
        for kind in KernelKind::ALL {
            let w = kind.self_weight([0.3, 0.7, 0.1]);
            assert!(w > 0.0 && w <= 1.0, "{kind:?}: {w}");
        }
    }
}
