//! Benchmark of the membrane force pass (elastic + viscous + volume) and of the shape analysis
//! (docs/design.md §8; issue 3): `capsules` icosphere capsules of frequency `subdivisions`
//! (n = 11: 2420 faces), on the current rayon pool. The CLI exposes it as
//! `capsflow bench --membrane`; set the thread count with `RAYON_NUM_THREADS` or a local pool.

use super::capsules::{Capsules, MembraneError, MembraneParams};
use super::mesh::Mesh;
use super::params::ForcePrecision;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Result of [`bench_membrane`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MembraneBench {
    /// Number of capsules.
    pub capsules: usize,
    /// Faces per capsule.
    pub faces_per_capsule: usize,
    /// Nodes per capsule.
    pub nodes_per_capsule: usize,
    /// Timed steps.
    pub steps: usize,
    /// Threads of the rayon pool it ran on.
    pub threads: usize,
    /// Arithmetic of the face kernel.
    #[serde(default)]
    pub force_precision: ForcePrecision,
    /// Force pass: nanoseconds per face per step (wall clock, median over the steps, which is
    /// robust against other processes stealing the cores now and then).
    pub force_ns_per_face: f64,
    /// Force pass: milliseconds per step.
    pub force_ms_per_step: f64,
    /// Shape analysis: nanoseconds per face per call (median).
    pub shape_ns_per_face: f64,
    /// Shape analysis: milliseconds per call (all capsules).
    pub shape_ms_per_step: f64,
}

impl std::fmt::Display for MembraneBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "membrane bench: {} capsules x {} faces, {} steps, {} threads, {:?} face kernel: forces {:.2} ns/face ({:.3} ms/step), shape {:.2} ns/face ({:.3} ms/step)",
            self.capsules,
            self.faces_per_capsule,
            self.steps,
            self.threads,
            self.force_precision,
            self.force_ns_per_face,
            self.force_ms_per_step,
            self.shape_ns_per_face,
            self.shape_ms_per_step
        )
    }
}

/// Times `steps` full membrane force passes (Skalak C = 1, Maxwell viscosity, volume penalty)
/// with the face kernel in `precision`, and shape analyses, of `capsules` deformed capsules;
/// the nodes move a little between steps (outside the timed region) so that the viscous branch
/// does real work.
pub fn bench_membrane(
    capsules: usize,
    subdivisions: usize,
    steps: usize,
    precision: ForcePrecision,
) -> Result<MembraneBench, MembraneError> {
    let r = 8.0;
    let params = MembraneParams {
        mu_m: 0.5,
        e_m: Some(0.05),
        k_v: 0.01,
        force_precision: precision,
        ..MembraneParams::skalak(0.005, 0.005)
    };
    let mut caps = Capsules::new(params)?;
    let t = caps.add_template(Mesh::icosphere(subdivisions, r, [0.0; 3])?)?;
    let side = (capsules as f64).cbrt().ceil() as usize;
    for c in 0..capsules {
        let (i, j, k) = (c % side, (c / side) % side, c / (side * side));
        let shift = [20.0 * i as f64, 20.0 * j as f64, 20.0 * k as f64];
        let x: Vec<[f64; 3]> = caps
            .template(t)
            .mesh
            .vertices
            .iter()
            .map(|v| {
                [
                    v[0] + 0.1 * v[2] + shift[0],
                    v[1] + shift[1],
                    v[2] + shift[2],
                ]
            })
            .collect();
        caps.add_capsule_with_positions(t, x)?;
    }
    let faces = caps.num_faces().max(1) as f64;
    let nudge = |caps: &mut Capsules, s: usize| {
        let a = 1e-3 * ((s as f64) * 0.1).sin();
        for p in caps.positions_mut() {
            p[0] += a * (p[2] % 20.0 - 10.0);
        }
    };
    caps.compute_forces(1.0);
    std::hint::black_box(caps.shapes());
    let mut t_force = Vec::with_capacity(steps);
    let mut t_shape = Vec::with_capacity(steps);
    for s in 0..steps.max(1) {
        nudge(&mut caps, s);
        let t0 = Instant::now();
        caps.compute_forces(1.0);
        t_force.push(t0.elapsed().as_secs_f64());
        let t0 = Instant::now();
        std::hint::black_box(caps.shapes());
        t_shape.push(t0.elapsed().as_secs_f64());
    }
    std::hint::black_box(caps.elastic_forces());
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        }
    };
    let (t_force, t_shape) = (median(&mut t_force), median(&mut t_shape));
    Ok(MembraneBench {
        capsules,
        faces_per_capsule: caps.template(t).mesh.faces.len(),
        nodes_per_capsule: caps.template(t).mesh.vertices.len(),
        steps,
        threads: rayon::current_num_threads(),
        force_precision: precision,
        force_ns_per_face: t_force / faces * 1e9,
        force_ms_per_step: t_force * 1e3,
        shape_ns_per_face: t_shape / faces * 1e9,
        shape_ms_per_step: t_shape * 1e3,
    })
}

#[cfg(test)]
mod tests {
    /// The benchmark: 400 capsules × 2420 faces. Run with
    /// `RAYON_NUM_THREADS=2 cargo test --release --lib membrane_bench_full -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn membrane_bench_full() {
        let b = super::bench_membrane(400, 11, 30, super::ForcePrecision::F64).unwrap();
        println!("{b}");
    }

    #[test]
    fn membrane_bench_runs_small() {
        for p in [super::ForcePrecision::F64, super::ForcePrecision::F32] {
            let b = super::bench_membrane(3, 2, 2, p).unwrap();
            assert_eq!(b.faces_per_capsule, 80);
            assert_eq!(b.force_precision, p);
            assert!(b.force_ns_per_face > 0.0 && b.shape_ns_per_face > 0.0);
        }
    }
}
